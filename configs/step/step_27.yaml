# @package _global_
# Step 27 — pathtracing.md §3.1 item 4, §6.  The pool's read conventions once secondary vertices write
# (pt.pool_write_depth 0: every vertex writes, so writers and readers differ in material and incident direction).
# reader_eval is the canonical; conv_b_writer_pdf (the writer's solid-angle pdf) and conv_a (1/M, no MIS against
# the writers' domains) are the notebook's failed approaches.  Confirms reader_eval (no carry out).
step:
  id: 27
  title: "WS-DI at every vertex: read conventions with secondary writers"
  question: >-
    Do the read conventions stay unbiased with secondary writers?
  variants:
    - {label: reader_eval, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 0, pool.read_convention: reader_eval}}
    - {label: conv_a, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 0, pool.read_convention: conv_a}}
    - {label: conv_b_writer_pdf, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 0, pool.read_convention: conv_b_writer_pdf}}
  baseline: reader_eval
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta]
    delta_metrics: [bias_pct, err_pct, art5]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.k_pool_secondary, pt.level_rule, pt.level_bias,
               pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal]
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64
