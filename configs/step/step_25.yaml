# @package _global_
# Step 25 — pathtracing.md §3.1 item 3, §6 (25–32).  Secondary writers: the PT-DI canonical (steps 19–24's
# carries, the pool at x_j) with lanes at x_j, j <= pt.pool_write_depth, of the Bayer phase also writing their
# fresh RIS winner into the pool (0 = every vertex).  Their inserts reach the next frame only (buffered), and
# restir_3d's primary readers see them too when pt.di_primary = restir_3d.  Collisions per frame are the
# pool_collisions column (x_1's and the secondary writers').
step:
  id: 25
  title: "WS-DI at every vertex: secondary writers"
  question: >-
    Should secondary vertices write into the pool?
  variants:
    - {label: depth_1, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 1}}
    - {label: depth_2, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 2}}
    - {label: depth_all, integrator: pt, params: {pt.di_secondary: pool, pt.pool_write_depth: 0}}
  baseline: depth_1
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, per_bounce, timing]
    delta_metrics: [err_pct, relmse]
    ratio_metrics: [pool_hit_pct_b1, pool_hit_pct_b2, pool_collisions]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter,
               pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal]
  carries_out: [pt.pool_write_depth]
  carry_rules:
    pt.pool_write_depth: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (pathtracing.md §6: 25–40)
