# @package _global_
# Step 08 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 8
  title: "History cap"
  question: >-
    mCap 5 vs 20 for the pool and the pixel reservoir.
  variants:
    - {label: restir_3d, integrator: restir_3d, sampler: light_bvh}
  baseline: restir_3d
  sweep: 
    pool.m_cap: [5, 20]
    restir.m_cap: [5, 20]
  tables:
    kinds: [metrics, timing]
  carries_in: [main.sampler]
  carries_out: [pool.m_cap, restir.m_cap]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
