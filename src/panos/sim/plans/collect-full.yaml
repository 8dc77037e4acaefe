# The full benchmark's training collection (docs/course.md): per-patch teleop on the `teleop` training
# course (never benchmarked), payloads 0-4 kg (4.5 and 5 kg stay unseen), 18 bags of 500 s each per
# payload = 12.5 h of simulated teleop, about 2,800 gravel/pebble crossings (~100 per terrain x payload
# x speed band in 0.4-0.9 m/s). Bags interleave payloads, so a collection cut short stays balanced.
# Run (resumable): nice -n 5 python -m panos.cli sim collect --plan src/panos/sim/plans/collect-full.yaml \
#   --out /work/data/collect-full --jobs 2
course: teleop
payloads_kg: [0.0, 1.0, 2.0, 3.0, 4.0]
bags_per_payload: 18
duration_s: 500.0
operator: per-patch
seed: 5000
camera: true
target_crossings: 100
