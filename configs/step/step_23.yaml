# @package _global_
# Step 23 — pathtracing.md §2 (multilevel fill), §6 (19–24).  Sparse coarse cells: pyramid writes (every pool
# writer also inserts at L+1 ... L+pt.write_levels), fallback reads (a reader whose cell is empty retries
# L+1 ... L+pt.read_fallback) and normal-keyed cells (pt.key_normal: the normal octant joins every key of the
# pool, x_1's too).  Baseline write_levels 0, read_fallback 0, key_normal off.  The table capacity stays
# hashgrid.auto_capacity (the spec's x (1 + write_levels) is an upper bound: a coarser level holds about a quarter
# of a finer level's cells); pool_collisions says where that is too small, pool_mb what the pool holds.
step:
  id: 23
  title: "PT DI: pyramid writes, fallback reads, normal-keyed cells"
  question: >-
    Do sparse coarse cells need pyramid writes, fallback reads or normal-keyed cells?
  variants:
    - {label: plain_keys, integrator: pt, params: {pt.di_secondary: pool, pt.key_normal: false}}
    - {label: normal_keys, integrator: pt, params: {pt.di_secondary: pool, pt.key_normal: true}}
  baseline: plain_keys
  sweep:
    pt.write_levels: [0, 1, 2]
    pt.read_fallback: [0, 1]
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, per_bounce, timing]
    delta_metrics: [err_pct, relmse]
    ratio_metrics: [pool_hit_pct_b1, pool_collisions, pool_mb]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf]
  carries_out: [pt.write_levels, pt.read_fallback, pt.key_normal]
  carry_rules:
    pt.write_levels: {metric: err_pct, spp: 16, pick: best}
    pt.read_fallback: {metric: err_pct, spp: 16, pick: best}
    pt.key_normal: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
