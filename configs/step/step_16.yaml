# @package _global_
# Step 16 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 16
  title: "ct x vt corners (BISTRO_CT)"
  question: >-
    Is art5 bit-identical across the four corners on Bistro b=0?
  variants:
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_on
  sweep: 
    viscache.ct: [2, 8]
    viscache.vt: [0.01, 0.3]
  tables:
    kinds: [metrics]
  carries_in: [viscache.decay_period]
  carries_out: []
scene: [bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
