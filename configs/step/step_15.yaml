# @package _global_
# Step 15 — BISTRO_DECAY: decay half-life x accelerated decay on disagreement (viscache.md §1.5, §4).
# The runaway-oscillation mechanism predicts ad > 0 regresses where keys get few observations per frame.
step:
  id: 15
  title: "Cache decay (BISTRO_DECAY)"
  question: >-
    Firefly-floor reframe; does accelerated decay on disagreement cause a runaway oscillation?
  variants:
    - {label: vanilla, integrator: vanilla, sampler: power}
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_off
  sweep:
    viscache.decay_period: [16, 64, 256]
    viscache.accel_decay_disagree: [0.0, 0.05, 0.1, 0.3]
  tables:
    kinds: [metrics, delta, cache, timing]
    delta_metrics: [art5, rmse, relmse]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: []
scene: [bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
