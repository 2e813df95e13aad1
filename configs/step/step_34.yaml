# @package _global_
# Step 34 — pathtracing.md §1.4, §6 (33–40).  The Russian-roulette policy at b = 8: roulette off against on with
# rr_start x rr_pmax (both inert at pt.rr false, so rr_off renders once).  The DI estimators are the WS-DI
# carries (step 32 is not configured: its two canonicals need per-variant carries).
step:
  id: 34
  title: "Multibounce: the Russian-roulette policy"
  question: >-
    Which Russian-roulette policy?
  variants:
    - {label: rr_off, integrator: pt, params: {pt.bounces: 8, pt.rr: false}}
    - {label: rr_on, integrator: pt, params: {pt.bounces: 8, pt.rr: true}}
  baseline: rr_off
  sweep:
    pt.rr_start: [1, 2, 3, 5]
    pt.rr_pmax: [0.9, 0.95, 1.0]
  tables:
    kinds: [metrics, equal_time, per_bounce, delta, timing]
    delta_metrics: [bias_pct, relmse]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth]
  carries_out: [pt.rr_start, pt.rr_pmax]
  carry_rules:
    pt.rr_start: {metric: relmse, spp: 16, pick: best, variants: [rr_on]}
    pt.rr_pmax: {metric: relmse, spp: 16, pick: best, variants: [rr_on]}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
