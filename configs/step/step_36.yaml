# @package _global_
# Step 36 — pathtracing.md §3.4 (CV-L), §6.  The per-cell radiance control variate (integrators/cv.py): at x_j,
# j >= pt.cv.start, the cell mean g of what the path collects from x_j on, plus a residual the CV's roulette keeps
# with probability q (unbiased: the cells are a snapshot of earlier frames).  cv.* knobs are inert at mode off,
# so cv_off renders once per b.  rad uses our survival rule (pt.cv.q_rule = pixel, ADRRS-style); rad_cell_rule the
# spec's q = clip(kappa rho_c, q_min, 1), which measured almost inert (integrators/cv.py).  Canonical 35 = every carry up to step 35 (the cache mode and q_min included).
step:
  id: 36
  title: "Multibounce: the cell-radiance control variate"
  question: >-
    Does the cell-radiance CV cut deep-bounce cost at equal error?
  variants:
    - {label: cv_off, integrator: pt, features: [viscache], params: {pt.cv.mode: "off"}}
    - {label: rad, integrator: pt, features: [viscache], params: {pt.cv.mode: rad, pt.cv.q_rule: pixel}}
    - {label: rad_cell_rule, integrator: pt, features: [viscache], params: {pt.cv.mode: rad, pt.cv.q_rule: cell}}
  baseline: cv_off
  sweep:
    pt.cv.start: [2, 3, 4]
    pt.bounces: [4, 8]
  tables:
    kinds: [metrics, equal_time, per_bounce, delta, ratio, timing]
    delta_metrics: [bias_pct, err_pct, relmse]
    ratio_metrics: [rays_per_px, cv_skip_pct_b1, cv_skip_pct_b2, cv_skip_pct_b3]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min]
  carries_out: [pt.cv.start]
  carry_rules:
    pt.cv.start: {metric: relmse, spp: 16, pick: best, variants: [rad]}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
