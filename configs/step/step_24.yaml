# @package _global_
# Step 24 — pathtracing.md §2, §6.  Jittered (pt.jitter) and dithered (pt.level_dither, static) lookups at
# secondary vertices on the PT-DI canonical (steps 19–23's carries; the pool at x_j in that row), and where the
# canonical stands against the vanilla path tracer (pt power, vanilla DI everywhere: jitter and dither are inert
# there, so it renders once per b).
step:
  id: 24
  title: "PT DI: jittered and dithered lookup; the PT-DI canonical"
  question: >-
    Does jittered and dithered lookup help the canonical PT-DI, and where does that canonical stand vs the vanilla path tracer?
  variants:
    - {label: pt_power, integrator: pt, sampler: power, params: {pt.di_primary: vanilla, pt.di_secondary: vanilla}}
    - {label: canonical, integrator: pt, params: {pt.di_secondary: pool}}
  baseline: pt_power
  sweep:
    pt.jitter: [0.0, 0.5, 1.0]
    pt.level_dither: [false, true]
    pt.bounces: [1, 2, 4]
  tables:
    kinds: [metrics, delta, per_bounce, timing, equal_time]
    delta_metrics: [err_pct, relmse]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.c_cone,
               pt.write_levels, pt.read_fallback, pt.key_normal]
  carries_out: [pt.jitter, pt.level_dither]
  carry_rules:
    pt.jitter: {metric: err_pct, spp: 16, pick: best, variants: [canonical]}
    pt.level_dither: {metric: err_pct, spp: 16, pick: best, variants: [canonical]}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
