# The full closed-loop benchmark (`panos evaluate --out DIR`; `make bench-full`). `panos evaluate
# --plan` prints the estimate: ~250 min on 2 cores, of which the 90-bag teaching collection ~62 until
# it is cached; `--report-only` reports a part-finished run as it stands
# (benchmarks/results/full/README.md).
# Runs go where they buy power: the cheap camera-less constant sweep on 48 calibration seeds carries
# the hazard table behind the references; each fall comparison a target names gets 96 paired runs
# (32 seeds x 3 payloads); Pareto points (every learned method at cautions 0, 0.25, 0.75), the
# second course and the other variants use fewer; the other sweep speeds run on calibration seeds only.
# 4.5 kg is never seen in training; no training data comes from mixed-b.
name: full
courses: [mixed, mixed-b]
payloads_kg: [0.0, 3.0, 4.5]
seeds: {first: 0, count: 3}
seed_groups:
  - courses: [mixed-b]
    methods: [panos-paper, panos-careful, "*@*", "constant:*"]
    seeds: []
  - courses: [mixed-b]
    seeds: {first: 0, count: 2}
  - methods: [panos, panos-nearmiss, extero-only, pca-vision, "constant:0.45", oracle-terrain, oracle-terrain-blind]
    seeds: {first: 0, count: 32}
  - methods: ["*@*"]
    seeds: {first: 0, count: 1}
  - methods: ["constant:1.0"]
    seeds: {first: 0, count: 3}
  - methods: ["constant:*"]
    seeds: []
# 48 calibration seeds (1,008 constant runs, ~47 min on 2 cores, camera-less): with 8 the references'
# Jeffreys hazard cannot show the 2 % budget at any speed; with 24 the current robot's sweep still
# puts even 0.3 m/s at 4.5 kg at 2.6 % per course (no fall at 0.3 or 0.45 m/s there), so oracle,
# oracle-terrain at 4.5 kg and the payload-blind schedule were the slowest speed, flagged; 48 gives
# oracle-terrain at 4.5 kg 0.75/0.6/0.45/0.3/0.75 m/s (1.9 %) and the blind schedule the same
# (benchmarks/references.py sizes it: benchmarks/results/references.md).
calibration_seeds: {first: 500, count: 48}
calibration_courses: [mixed]
sweep_speeds_mps: [0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2]
nominal_speed_mps: 1.0
# panos-nearmiss: panos trained with --hazard-labels near-miss (its hazard never sees a recorded
# fall), on panos's seeds, so the two compare pairwise.
methods: [oracle, oracle-terrain, oracle-terrain-blind, extero-only, pca-vision, panos-paper, panos, panos-nearmiss, panos-careful]
caution: 0.25
careful_caution: 1.0
pareto_methods: [panos, extero-only, pca-vision]
caution_levels: [0.0, 0.75]
fall_budget: 0.02
# The references' hazard: the Jeffreys posterior mean (null), calibrated out of sample
# (benchmarks/references.py); a level in (0, 1) takes that upper credible quantile instead.
reference_quantile: null
collect:
  # The whole teaching collection of panos/sim/plans/collect-full.yaml (same course, payloads, seeds,
  # operator; bags recorded with the robot's stall recovery): per-patch teleop on the `teleop`
  # training course (never benchmarked; no data from mixed or mixed-b), payloads 0-4 kg (4.5 kg
  # unseen), 18 bags of 500 s per payload = 12.5 h of simulated teleop, ~100 crossings per hazardous
  # terrain x payload x band cell (docs/course.md sizes it). The bags live in the content-addressed
  # collection cache ($PANOS_CACHE, default ~/.cache/panos): `panos sim collect --plan
  # src/panos/sim/plans/collect-full.yaml --cache --jobs 2` records the same folder ahead of time.
  courses: [teleop]
  payloads_kg: [0.0, 1.0, 2.0, 3.0, 4.0]
  bags_per_payload: 18
  duration_s: 500.0
  speed_range_mps: [0.2, 1.2]
  seed: 5000
  operator: per-patch
train:
  epochs: 30
  batch_size: 256
  backbone: patchstats
  extra:
    hazard:
      # The posterior mean of the fall hazard (the training default since the decision rule; the
      # price of a fall, derived from fall_budget, carries the caution). The 95 % bound (1.645) put
      # every target at the 0.24 m/s floor on 83 min of teleop with ~15 falls (docs/model.md).
      ucb_z: 0.0
# Issue 25: a load that changes on the way, on mixed at x = 8 m (its grass patch, before gravel and
# pebble): pickup 0 -> 3 kg, drop 4.5 -> 0 kg. panos-frozen is panos with its payload estimate frozen
# at its first second (no adaptation); the references drive, per patch, their plan for the mass
# carried there. Seeds 0-31: the runs pair with the same methods' constant-payload runs.
scenarios:
  - name: pickup
    seeds: {first: 0, count: 32}
    methods: [panos, panos-frozen, extero-only, pca-vision, "constant:0.45", oracle, oracle-terrain, oracle-terrain-blind]
  - name: drop
    seeds: {first: 0, count: 32}
    methods: [panos, panos-frozen, extero-only, pca-vision, "constant:0.45", oracle, oracle-terrain, oracle-terrain-blind]
targets:
  # Issue 9: payload awareness.
  - {name: "pebble command at 0 kg", kind: per_patch_command, method: panos, terrain: pebble, payloads: [0.0], op: ge, threshold: 0.6}
  - {name: "pebble command at 4.5 kg", kind: per_patch_command, method: panos, terrain: pebble, payloads: [4.5], op: le, threshold: 0.5}
  - {name: "concrete command", kind: per_patch_command, method: panos, terrain: concrete, op: ge, threshold: 0.95}
  # Issue 23: the load's effect survives to the command; terrain-blind speed where it is safe.
  - {name: "pebble command falls with the load", kind: command_drop, method: panos, terrain: pebble, payloads: [0.0, 4.5], pooled: true, threshold: 0.1}
  - {name: "concrete command vs oracle-terrain", kind: command_ratio, method: panos, reference: oracle-terrain, terrain: concrete, threshold: 0.9}
  - {name: "faster than constant:0.45", kind: paired_time_faster, method: panos, reference: "constant:0.45", pooled: true}
  - {name: "payload MAE, training payloads", kind: payload_mae, method: panos, payloads: seen, pooled: true, threshold: 0.4}
  - {name: "payload MAE, unseen 4.5 kg", kind: payload_mae, method: panos, payloads: unseen, threshold: 0.8}
  - {name: "falls not above constant:0.45", kind: fall_not_worse, method: panos, reference: "constant:0.45", pooled: true, min_pairs: 96}
  - {name: "time vs oracle-terrain", kind: time_ratio, method: panos, reference: oracle-terrain, threshold: 1.1}
  - {name: "payload-awareness gap closed", kind: gap_closed, method: panos, reference: oracle-terrain, baseline: oracle-terrain-blind, pooled: true, threshold: 0.6}
  - {name: "faster than extero-only", kind: paired_time_faster, method: panos, reference: extero-only, pooled: true}
  - {name: "faster than pca-vision", kind: paired_time_faster, method: panos, reference: pca-vision, pooled: true}
  - {name: "falls not above extero-only", kind: fall_not_worse, method: panos, reference: extero-only, pooled: true, min_pairs: 96}
  - {name: "falls not above pca-vision", kind: fall_not_worse, method: panos, reference: pca-vision, pooled: true, min_pairs: 96}
  # Issue 18: each model's own hazard, calibrated in closed loop; falls withheld (panos-nearmiss).
  - {name: "calibrated in closed loop", kind: fall_calibrated, method: panos}
  - {name: "calibrated in closed loop, falls withheld", kind: fall_calibrated, method: panos-nearmiss}
  - {name: "falls withheld: within budget", kind: fall_rate_max, method: panos-nearmiss, pooled: true, threshold: 0.02}
  - {name: "falls withheld: time vs oracle-terrain", kind: time_ratio, method: panos-nearmiss, reference: oracle-terrain, pooled: true, threshold: 1.3}
  # Issue 10: a course with a safe floor.
  - {name: "safe floor", kind: fall_rate_max, method: "constant:0.3", threshold: 0.005}
  # The paper's stability claim (issue 5).
  - {name: "careful jerk vs constant:1.0, no payload", kind: jerk_reduction, method: panos-careful, reference: "constant:1.0", payloads: [0.0], threshold: 0.45}
  - {name: "careful jerk vs constant:1.0, payload", kind: jerk_reduction, method: panos-careful, reference: "constant:1.0", payloads: [3.0, 4.5], pooled: true, threshold: 0.55}
