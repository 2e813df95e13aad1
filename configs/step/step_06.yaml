# @package _global_
# Step 06 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 6
  title: "Pool read"
  question: >-
    Which read convention and K_pool? (Seed: writer-pdf Conv B fireflies on Sponza; reader-eval fixes it.)
  variants:
    - {label: reader_eval, integrator: restir_3d, params: {pool.read_convention: reader_eval}}
    - {label: conv_a, integrator: restir_3d, params: {pool.read_convention: conv_a}}
    - {label: conv_b_writer_pdf, integrator: restir_3d, params: {pool.read_convention: conv_b_writer_pdf}}
  baseline: reader_eval
  sweep: 
    pool.k_pool: [16, 24, 64]
  tables:
    kinds: [delta, timing]
  carries_in: [pool.slots_per_cell, pool.k_pre, pool.bayer_n]
  carries_out: [pool.k_pool, pool.read_convention]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
