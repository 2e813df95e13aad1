# @package _global_
# Step 12 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 12
  title: "Visibility cache on DI"
  question: >-
    What does the cache save in rays, and what does it cost in quality?
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_off
  sweep: {}
  tables:
    kinds: [delta, ratio, timing, equal_time]
  carries_in: []
  carries_out: [viscache.ct, viscache.vt]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
