# @package _global_
# Step 17 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 17
  title: "Multibounce taxonomy"
  question: >-
    Scene class x bounce depth: rays, OkLab err, psnr, relmse with and without the cache.
  variants:
    - {label: pt_vanilla, integrator: pt, sampler: power}
    - {label: pt_cache, integrator: pt, sampler: light_bvh, features: [viscache]}
  baseline: pt_vanilla
  sweep: 
    pt.bounces: [0, 1, 4]
  tables:
    kinds: [metrics, delta, ratio]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: []
scene: [sponza, bistro_interior]
spp: [4, 16]
seeds: 3
warmup: 16
