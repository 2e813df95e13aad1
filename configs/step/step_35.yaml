# @package _global_
# Step 35 — pathtracing.md §3.4, §6.  Unbiased cache skipping (viscache cv_rr: V^ = mu + B (V - mu) / q at every
# vertex) against the biased skip, and the roulette floor q_min (inert without the cache: cache_off renders once).
step:
  id: 35
  title: "Multibounce: unbiased vs biased cache skipping"
  question: >-
    In multibounce, what does unbiased cache skipping cost versus the biased skip?
  variants:
    - {label: cache_off, integrator: pt}
    - {label: skip, integrator: pt, features: [viscache], params: {viscache.mode: skip, pt.vis_secondary: readwrite}}
    - {label: cv_rr, integrator: pt, features: [viscache], params: {viscache.mode: cv_rr, pt.vis_secondary: readwrite}}
  baseline: cache_off
  sweep:
    viscache.q_min: [0.02, 0.0625, 0.25]
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, equal_time]
    delta_metrics: [bias_pct, err_pct, relmse]
    ratio_metrics: [rays_traced_pct]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax]
  carries_out: [viscache.mode, viscache.q_min]
  carry_rules:
    viscache.mode: {metric: relmse, spp: 16, pick: best}
    viscache.q_min: {metric: relmse, spp: 16, pick: best, variants: [cv_rr]}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
