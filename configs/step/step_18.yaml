# @package _global_
# Step 18 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 18
  title: "Wilson two-tier ct; timing mode; prepass A/B"
  question: >-
    Does Wilson ct collapse the vt regimes; is prepass-off a universal x64 win?
  variants:
    - {label: restir_3d, integrator: restir_3d}
    - {label: restir_3d_wilson, integrator: restir_3d, features: [viscache], params: {viscache.wilson: true}}
    - {label: restir_3d_prepass, integrator: restir_3d, params: {pool.prepass: true}}
  baseline: restir_3d
  sweep: {}
  tables:
    kinds: [timing, delta]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: [viscache.wilson, pool.prepass]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [64]
seeds: 3
warmup: 16
