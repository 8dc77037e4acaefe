# The full closed-loop benchmark (`panos evaluate --out DIR`): issue #5's protocol.
# Every method runs on the same courses x payloads x seeds; 4.5 kg is never seen in training.
# Training data: 6 x 2 min of teleop at each of 0, 1.5 and 3 kg (36 min, ~13 falls).
name: full
courses: [mixed]
payloads_kg: [0.0, 3.0, 4.5]
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
sweep_speeds_mps: [0.3, 0.45, 0.6, 0.75, 0.9, 1.0, 1.2]
nominal_speed_mps: 1.0
methods: [oracle, oracle-terrain, extero-only, pca-vision, panos-paper, panos, panos-careful]
caution: 0.25
careful_caution: 1.0
caution_levels: []
collect:
  courses: [mixed]
  payloads_kg: [0.0, 1.5, 3.0]
  bags_per_payload: 6
  duration_s: 120.0
  speed_range_mps: [0.3, 1.2]
  seed: 1000
train:
  epochs: 30
  batch_size: 256
  backbone: patchstats
