# @package _global_
# Step 15 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 15
  title: "Cache decay (BISTRO_DECAY)"
  question: >-
    Firefly floor vs decay period; the runaway-oscillation diagnosis.
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_off
  sweep: 
    viscache.decay_period: [16, 64, 256]
    viscache.accel_decay_disagree: [0.0, 0.05, 0.1, 0.3]
  tables:
    kinds: [metrics, delta]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: [viscache.decay_period, viscache.accel_decay_disagree]
scene: [bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
