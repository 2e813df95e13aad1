# @package _global_
# Step 38 — pathtracing.md §3.4, §6.  Terminating into cells (biased_terminate: the cell mean replaces the rest of
# the path wherever the cell is trusted and the path spread exceeds the cell; SHaRC's query rule, NRC's
# termination) against the unbiased rad.  A labelled failed-approach candidate: its bias_pct is the verdict.
step:
  id: 38
  title: "Multibounce: terminating into cells (biased)"
  question: >-
    Is terminating into cells (biased) worth its bias?
  variants:
    - {label: rad, integrator: pt, features: [viscache], params: {pt.cv.mode: rad, pt.bounces: 8}}
    - {label: biased_terminate, integrator: pt, features: [viscache], params: {pt.cv.mode: biased_terminate, pt.bounces: 8}}
  baseline: rad
  sweep:
    pt.cv.start: [2, 3]
  tables:
    kinds: [metrics, delta, equal_time, timing]
    delta_metrics: [bias_pct, rmse, relmse, art5]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.alpha, pt.cv.kappa]
  carries_out: [pt.cv.mode]
  carry_rules:
    pt.cv.mode: {metric: relmse, spp: 16, pick: best, bias_parity_with: rad}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
