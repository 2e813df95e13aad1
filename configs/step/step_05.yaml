# @package _global_
# Step 05 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 5
  title: "Pool fill"
  question: >-
    Which pre-pass sampler, K_pre and Bayer N fill the cell pool best?  Is the pre-pass needed at all, and
    does Bitterli RIS at insert (writer's p_hat) hurt? (Seed: prepass off is algorithm-neutral.)
  variants:
    - {label: prepass_pdf_mipmap, integrator: restir_3d, params: {pool.prepass: true, pool.prepass_sampler: pdf_mipmap}}
    - {label: prepass_light_bvh, integrator: restir_3d, params: {pool.prepass: true, pool.prepass_sampler: light_bvh}}
    - {label: prepass_power, integrator: restir_3d, params: {pool.prepass: true, pool.prepass_sampler: power}}
    - {label: no_prepass, integrator: restir_3d, params: {pool.prepass: false}}
    - {label: bitterli_insert, integrator: restir_3d, params: {pool.insert: bitterli_ris}}
  baseline: prepass_pdf_mipmap
  sweep: 
    pool.k_pre: [32, 64]
    pool.bayer_n: [1, 2, 4, 8]
  tables:
    kinds: [delta, timing]
  carries_in: [pool.slots_per_cell]
  carries_out: [pool.k_pre, pool.prepass_sampler, pool.bayer_n]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
