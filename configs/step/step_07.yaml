# @package _global_
# Step 07 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 7
  title: "Main-pass sampler and fresh candidates"
  question: >-
    light_bvh vs pdf_mipmap in the main pass (seed: BistroInt +1.47 pp); pool-only, no fresh K-RIS (seed: Sponza_x1 +9 pp).
  variants:
    - {label: main_light_bvh, integrator: restir_3d, params: {main.sampler: light_bvh}}
    - {label: main_pdf_mipmap, integrator: restir_3d, params: {main.sampler: pdf_mipmap}}
    - {label: pool_only, integrator: restir_3d, params: {pool.fresh: false}}
  baseline: main_light_bvh
  sweep: {}
  tables:
    kinds: [delta, timing]
  carries_in: [pool.k_pool, pool.read_convention]
  carries_out: [main.sampler]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [1, 4]
seeds: 3
warmup: 16
