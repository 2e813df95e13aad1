# @package _global_
# Step 29 — pathtracing.md §3.2, §6.  Who trains the visibility cache at secondary vertices: off (x_{j>=2}
# always trace), read (answered, their rays do not train the cache), readwrite (every traced query trains it).
# The PT-DI canonical's pool at x_j with the cache (its carried ct / vt) at every vertex.
step:
  id: 29
  title: "WS-DI at every vertex: who trains the visibility cache"
  question: >-
    Who trains the visibility cache at secondary vertices?
  variants:
    - {label: vis_off, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.vis_secondary: "off"}}
    - {label: vis_read, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.vis_secondary: read}}
    - {label: vis_readwrite, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, pt.vis_secondary: readwrite}}
  baseline: vis_off
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, ratio, delta, per_bounce]
    delta_metrics: [bias_pct, err_pct, relmse]
    ratio_metrics: [rays_traced_pct, rays_per_px_b1, rays_per_px_b2]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt]
  carries_out: [pt.vis_secondary]
  carry_rules:
    pt.vis_secondary: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64
