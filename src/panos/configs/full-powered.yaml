# The powered benchmark for a Ray cluster (`panos evaluate --config full-powered.yaml --executor ray
# --address ADDR --out DIR`; `make bench-powered`): both courses at full power. Every fall comparison
# a target names gets 192 paired runs per course (64 seeds x 3 payloads), the constant sweep 48
# calibration seeds on each course (constant:0.3 alone gets 336 runs per course, so that a 0.5 %
# floor can be shown), Pareto points 16 seeds for every learned method. `panos evaluate --plan`
# prints the estimate: about 1,220 core-minutes (~10 h on 2 cores; ~20 min of runs on a 64-CPU Ray
# cluster, after ~10 min of collection and training, which parallelise over bags and variants only).
name: full-powered
courses: [mixed, mixed-b]
payloads_kg: [0.0, 3.0, 4.5]
seeds: {first: 0, count: 16}
seed_groups:
  - methods: [panos, extero-only, pca-vision, panos-paper, "constant:0.3", "constant:0.45", oracle-terrain, oracle-terrain-blind]
    seeds: {first: 0, count: 64}
calibration_seeds: {first: 500, count: 48}
calibration_courses: [mixed, mixed-b]
sweep_speeds_mps: [0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2]
nominal_speed_mps: 1.0
methods: [oracle, oracle-terrain, oracle-terrain-blind, extero-only, pca-vision, panos-paper, panos, panos-careful]
caution: 0.25
careful_caution: 1.0
pareto_methods: [panos, extero-only, pca-vision]
caution_levels: [0.0, 0.5, 0.75]
fall_budget: 0.02
collect:
  courses: [mixed]
  payloads_kg: [0.0, 1.0, 2.0, 3.0, 4.0]
  bags_per_payload: 8
  duration_s: 120.0
  speed_range_mps: [0.3, 1.2]
  seed: 1000
  operator: per-patch
train:
  epochs: 30
  batch_size: 256
  backbone: patchstats
targets:
  # Issue 9: payload awareness.
  - {name: "pebble command at 0 kg", kind: per_patch_command, method: panos, terrain: pebble, payloads: [0.0], op: ge, threshold: 0.6}
  - {name: "pebble command at 4.5 kg", kind: per_patch_command, method: panos, terrain: pebble, payloads: [4.5], op: le, threshold: 0.5}
  - {name: "concrete command", kind: per_patch_command, method: panos, terrain: concrete, op: ge, threshold: 0.95}
  - {name: "payload MAE, training payloads", kind: payload_mae, method: panos, payloads: seen, pooled: true, threshold: 0.4}
  - {name: "payload MAE, unseen 4.5 kg", kind: payload_mae, method: panos, payloads: unseen, threshold: 0.8}
  - {name: "falls not above constant:0.45", kind: fall_not_worse, method: panos, reference: "constant:0.45", pooled: true, min_pairs: 96}
  - {name: "time vs oracle-terrain", kind: time_ratio, method: panos, reference: oracle-terrain, threshold: 1.1}
  - {name: "payload-awareness gap closed", kind: gap_closed, method: panos, reference: oracle-terrain, baseline: oracle-terrain-blind, pooled: true, threshold: 0.6}
  - {name: "faster than extero-only", kind: paired_time_faster, method: panos, reference: extero-only, pooled: true}
  - {name: "faster than pca-vision", kind: paired_time_faster, method: panos, reference: pca-vision, pooled: true}
  - {name: "falls not above extero-only", kind: fall_not_worse, method: panos, reference: extero-only, pooled: true, min_pairs: 96}
  - {name: "falls not above pca-vision", kind: fall_not_worse, method: panos, reference: pca-vision, pooled: true, min_pairs: 96}
  # Issue 10: a course with a safe floor.
  - {name: "safe floor", kind: fall_rate_max, method: "constant:0.3", threshold: 0.005}
  # The paper's stability claim (issue 5).
  - {name: "careful jerk vs constant:1.0, no payload", kind: jerk_reduction, method: panos-careful, reference: "constant:1.0", payloads: [0.0], threshold: 0.45}
  - {name: "careful jerk vs constant:1.0, payload", kind: jerk_reduction, method: panos-careful, reference: "constant:1.0", payloads: [3.0, 4.5], pooled: true, threshold: 0.55}
