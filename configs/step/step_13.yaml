# @package _global_
# Step 13 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 13
  title: "vt sweep (SPONZA_VT)"
  question: >-
    Per-metric vt optima; art5 vs rmse anti-correlation; SPP dependence.
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_off
  sweep: 
    viscache.vt: [0.001, 0.01, 0.1, 0.3]
  tables:
    kinds: [metrics, delta, timing]
  carries_in: [viscache.ct]
  carries_out: [viscache.vt]
scene: [sponza]
spp: [4, 16]
seeds: 3
warmup: 16
