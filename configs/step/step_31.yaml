# @package _global_
# Step 31 — pathtracing.md §3.2, §6.  Up to which bounce the visibility cache pays: it answers x_j only for
# j <= pt.cache_depth (0: every vertex, the baseline).  The pool at x_j stays at every vertex (its depth is
# pt.pool_write_depth's question, step 25).
step:
  id: 31
  title: "WS-DI at every vertex: the cache's depth"
  question: >-
    Up to which bounce do pool and visibility cache pay?
  variants:
    - {label: depth_all, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.cache_depth: 0}}
    - {label: depth_1, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.cache_depth: 1}}
    - {label: depth_2, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.cache_depth: 2}}
    - {label: depth_4, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.cache_depth: 4}}
  baseline: depth_all
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, per_bounce, equal_time, timing, delta]
    delta_metrics: [err_pct, relmse]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.vis_secondary, viscache.pt_level_offset]
  carries_out: [pt.cache_depth]
  carry_rules:
    pt.cache_depth: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64
