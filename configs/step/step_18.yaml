# @package _global_
# Step 18 — Wilson two-tier ct, timing mode, prepass A/B (viscache.md §4).  Timing rows: diagnostics
# out of the compiled graph (timing_mode: true, the notebook's LADDER_TIMING_MODE=1).
step:
  id: 18
  title: "Wilson two-tier ct; timing mode; prepass A/B"
  question: >-
    Does Wilson ct collapse the vt regimes; is prepass-off a universal x64 win?
  variants:
    - {label: restir_3d, integrator: restir_3d}
    - {label: cache, integrator: restir_3d, features: [viscache]}
    - {label: cache_wilson, integrator: restir_3d, features: [viscache],
       params: {viscache.wilson: true, viscache.wilson_z: 1.645, viscache.wilson_eps: 0.01}}
    - {label: prepass, integrator: restir_3d, params: {pool.prepass: true}}
    - {label: cache_normal_addr, integrator: restir_3d, features: [viscache], params: {viscache.normal_addr: true}}
  baseline: restir_3d
  sweep: {}
  tables:
    kinds: [timing, delta, metrics, cache]
    delta_metrics: [rmse, err_pct, art5]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16, 64]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
timing_mode: true
