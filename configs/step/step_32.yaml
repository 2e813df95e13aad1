# @package _global_
# Step 32 — pathtracing.md §3, §6 (25–32).  The net result of world-space ReSTIR DI at every vertex: the canonical
# of step 31 (every 19–31 carry: secondary writers, the DI budget, slot ageing, the visibility cache at every
# vertex and its level offset and depth) against the PT-DI canonical of step 24 and the vanilla path tracer.
# canonical_24 is the 31 row with the 25–31 choices set back to step 24's (x_1 writes only, the default slot
# budget, no ageing, no visibility cache); pt.n_local_secondary stays the carried one (step 26 re-decides the
# value step 20 chose, and the carries keep only the latest).
step:
  id: 32
  title: "WS-DI at every vertex: the net result"
  question: >-
    Net result of WS-ReSTIR DI at every vertex
  variants:
    - {label: canonical_24, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 1,
                                                     pt.k_pool_secondary: 8, pt.pool_max_age: 0}}
    - {label: canonical_31, integrator: pt, features: [viscache], params: {pt.di_secondary: pool}}
    - {label: pt_power, integrator: pt, sampler: power, params: {pt.di_primary: vanilla, pt.di_secondary: vanilla}}
  baseline: canonical_24
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, per_bounce, equal_time, timing]
    delta_metrics: [err_pct, relmse]
    ratio_metrics: [rays_per_px, rays_traced_pct]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter,
               pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth,
               pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.vis_secondary,
               viscache.pt_level_offset, pt.cache_depth]
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (pathtracing.md §6: 25–40)
