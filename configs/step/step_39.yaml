# @package _global_
# Step 39 — pathtracing.md §3.4, §6.  Bounce count against the two control variates at equal time: no CV, the
# visibility CV (viscache cv_rr at every vertex) and cv_rr plus the radiance CV.  The spec's baseline is no CV at
# b = 4, a point of the b sweep: the delta and equal-time tables compare at equal b.
step:
  id: 39
  title: "Multibounce: b x CV at equal time"
  question: >-
    Which b x CV combination wins at equal time?
  variants:
    - {label: no_cv, integrator: pt, params: {pt.cv.mode: "off"}}
    - {label: cv_rr, integrator: pt, features: [viscache], params: {viscache.mode: cv_rr, pt.vis_secondary: readwrite, pt.cv.mode: "off"}}
    - {label: cv_rr_rad, integrator: pt, features: [viscache], params: {viscache.mode: cv_rr, pt.vis_secondary: readwrite, pt.cv.mode: rad}}
  baseline: no_cv
  sweep:
    pt.bounces: [2, 4, 8]
  tables:
    kinds: [metrics, equal_time, delta, timing]
    delta_metrics: [relmse, err_pct]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.start, pt.cv.alpha, pt.cv.kappa]
  carries_out: []
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
