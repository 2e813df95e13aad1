# @package _global_
# Step 37 — pathtracing.md §3.4, §6.  The CV coefficient alpha (R̂' = alpha g + (B/q)(R̂ - alpha g); 0 is plain
# roulette) and the survival scale kappa (q = clip(kappa rho_c, q_min, 1)).  The spec's baseline is rad at 1 / 2, a
# point of the sweep; the delta table compares every point with the CV off (inert cv.* knobs: it renders once).
step:
  id: 37
  title: "Multibounce: CV coefficient and survival scale"
  question: >-
    Which CV coefficient and survival scale?
  variants:
    - {label: cv_off, integrator: pt, features: [viscache], params: {pt.cv.mode: "off", pt.bounces: 8}}
    - {label: rad, integrator: pt, features: [viscache], params: {pt.cv.mode: rad, pt.bounces: 8}}
  baseline: cv_off
  sweep:
    pt.cv.alpha: [0.5, 0.8, 1.0]
    pt.cv.kappa: [1.0, 2.0, 4.0]
  tables:
    kinds: [metrics, equal_time, delta, optimum, timing]
    delta_metrics: [bias_pct, relmse]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.start]
  carries_out: [pt.cv.alpha, pt.cv.kappa]
  carry_rules:
    pt.cv.alpha: {metric: relmse, spp: 16, pick: best, variants: [rad]}
    pt.cv.kappa: {metric: relmse, spp: 16, pick: best, variants: [rad]}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
