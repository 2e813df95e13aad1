# @package _global_
# Step 40 — pathtracing.md §6.  The canonical multibounce path tracer on the matrix: canonical 40 (every carry
# 19–38: the WS-DI canonical plus the roulette policy, the cache mode and q_min and the radiance CV) against
# canonical 32 (the same row with the 34–38 choices set back to their defaults: roulette 3 / 0.95, the cache's
# skip mode with its default q_min, no radiance CV).
step:
  id: 40
  title: "Multibounce: the canonical path tracer"
  question: >-
    Canonical multibounce on the matrix
  variants:
    - {label: canonical_32, integrator: pt, features: [viscache], params: {pt.rr_start: 3, pt.rr_pmax: 0.95, viscache.mode: skip, pt.cv.mode: "off"}}
    - {label: canonical_40, integrator: pt, features: [viscache]}
  baseline: canonical_32
  sweep:
    pt.bounces: [1, 2, 4, 8]
  tables:
    kinds: [metrics, per_bounce, delta, timing, equal_time]
    delta_metrics: [err_pct, relmse]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.start, pt.cv.alpha, pt.cv.kappa, pt.cv.mode]
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64
