# @package _global_
# Step 30 — pathtracing.md §3.2, §6.  The visibility cache's receiver level at deep vertices: x_{j>=2} add
# viscache.pt_level_offset levels to the camera rule's receiver cell (coarser cells: more sharing, a skip's
# error scaled by beta_j).  One row per offset so the delta table compares each with offset 0.
step:
  id: 30
  title: "WS-DI at every vertex: the cache's receiver level at deep vertices"
  question: >-
    Which receiver level does the visibility cache need at deep vertices?
  variants:
    - {label: offset_0, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, viscache.pt_level_offset: 0}}
    - {label: offset_1, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, viscache.pt_level_offset: 1}}
    - {label: offset_2, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, viscache.pt_level_offset: 2}}
    - {label: offset_3, integrator: pt, features: [viscache], params: {pt.di_secondary: pool, viscache.pt_level_offset: 3}}
  baseline: offset_0
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, per_bounce]
    delta_metrics: [bias_pct, err_pct, relmse]
    ratio_metrics: [rays_traced_pct, rays_per_px_b1, rays_per_px_b2]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.vis_secondary]
  carries_out: [viscache.pt_level_offset]
  carry_rules:
    viscache.pt_level_offset: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64
