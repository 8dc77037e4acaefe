# `make demo`: the benchmark made small enough for a fresh 2-core machine in under 20 minutes:
# same methods and course as full.yaml, but 2 evaluation seeds, 3 calibration seeds for the hazard
# table and the references, 6 sweep speeds, 3 two-minute bags per training payload, 30 epochs, a
# two-point caution sweep of panos for the Pareto plot, and only the unloaded and the unseen heavy
# payload in evaluation. Its fall figures are far too few to tell anything: the intervals say so.
name: demo
courses: [mixed]
payloads_kg: [0.0, 4.5]
seeds: [0, 1]
calibration_seeds: {first: 500, count: 3}
sweep_speeds_mps: [0.3, 0.45, 0.6, 0.8, 1.0, 1.2]
nominal_speed_mps: 1.0
methods: [oracle, oracle-terrain, oracle-terrain-blind, extero-only, pca-vision, panos-paper, panos, panos-careful]
caution: 0.25
careful_caution: 1.0
pareto_methods: [panos]
caution_levels: [0.0, 0.75]
seed_groups:
  - methods: ["*@*"]
    seeds: [0]
fall_budget: 0.02
collect:
  courses: [mixed]
  payloads_kg: [0.0, 3.0]
  bags_per_payload: 3
  duration_s: 120.0
  speed_range_mps: [0.3, 1.2]
  seed: 1000
train:
  epochs: 30
  batch_size: 256
  backbone: patchstats
# Issue 25's load-change scenarios at 2 seeds (their checks read n/a or underpowered here; without a
# 3 kg evaluation payload pickup has no reference plan and no constant 3 kg runs to compare with).
scenarios:
  - name: pickup
    seeds: [0, 1]
    methods: [panos, panos-frozen, extero-only, pca-vision, "constant:0.45", oracle, oracle-terrain, oracle-terrain-blind]
  - name: drop
    seeds: [0, 1]
    methods: [panos, panos-frozen, extero-only, pca-vision, "constant:0.45", oracle, oracle-terrain, oracle-terrain-blind]
targets:
  - {name: "time vs oracle-terrain", kind: time_ratio, method: panos, reference: oracle-terrain, threshold: 1.1}
  - {name: "falls not above constant:0.45", kind: fall_not_worse, method: panos, reference: "constant:0.45", pooled: true}
  - {name: "faster than extero-only", kind: paired_time_faster, method: panos, reference: extero-only, pooled: true}
  - {name: "payload-awareness gap closed", kind: gap_closed, method: panos, reference: oracle-terrain, baseline: oracle-terrain-blind, pooled: true, threshold: 0.6}
  - {name: "payload MAE, unseen 4.5 kg", kind: payload_mae, method: panos, payloads: unseen, threshold: 0.8}
  - {name: "pebble command at 0 kg", kind: per_patch_command, method: panos, terrain: pebble, payloads: [0.0], op: ge, threshold: 0.6}
  - {name: "pebble command falls with the load", kind: command_drop, method: panos, terrain: pebble, payloads: [0.0, 4.5], pooled: true, threshold: 0.1}
  - {name: "faster than constant:0.45", kind: paired_time_faster, method: panos, reference: "constant:0.45"}
  - {name: "safe floor", kind: fall_rate_max, method: "constant:0.3", threshold: 0.005}
  - {name: "careful jerk vs constant:1.0, payload", kind: jerk_reduction, method: panos-careful, reference: "constant:1.0", payloads: [4.5], threshold: 0.55}
