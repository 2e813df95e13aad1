# @package _global_
# Step 26 — pathtracing.md §3.1, §6 (25–32).  The DI budget at deep vertices of the pool estimator: fresh RIS
# candidates x pool slots.  The spec's baseline is the 8/8 point of the same estimator; the delta table compares
# rows at equal knob values, so this file's baseline is vanilla DI at the secondary vertices (both knobs inert
# there: it renders once per b and is compared with every budget) and the 8/8 point is a row of the sweep.  The
# equal-time table is the verdict.
step:
  id: 26
  title: "WS-DI at every vertex: the DI budget at deep vertices"
  question: >-
    What is the cheapest DI budget at deep vertices?
  variants:
    - {label: di_vanilla, integrator: pt, params: {pt.di_secondary: vanilla}}
    - {label: pool_budget, integrator: pt, params: {pt.di_secondary: pool}}
  baseline: di_vanilla
  sweep:
    pt.n_local_secondary: [1, 4, 8]
    pt.k_pool_secondary: [4, 8, 16]
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, equal_time, delta, per_bounce, timing]
    delta_metrics: [err_pct, relmse]
  carries_in: [sampler, pt.di_primary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal,
               pt.pool_write_depth]
  carries_out: [pt.n_local_secondary, pt.k_pool_secondary]
  carry_rules:
    pt.n_local_secondary: {metric: err_pct, spp: 16, pick: smallest_at_parity, variants: [pool_budget]}
    pt.k_pool_secondary: {metric: err_pct, spp: 16, pick: smallest_at_parity, variants: [pool_budget]}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (pathtracing.md §6: 25–40)
