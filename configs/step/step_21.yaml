# @package _global_
# Step 21 — pathtracing.md §2, §6 (19–24).  The grid level of secondary vertices x_j, j >= 2, when they read the
# primary-written restir_3d pool (pt.di_secondary = pool in every row: the multilevel rows need the pool even if
# step 20 carried another estimator).  At x_1 every rule is restir_3d's level (T8).  pool_hit_pct_b1 is the share
# of live lanes at x_2 whose cell the pool holds.
step:
  id: 21
  title: "PT DI: the per-vertex level rule"
  question: >-
    Which per-vertex level rule?
  variants:
    - {label: rule_camera, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: camera}}
    - {label: rule_primary, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: primary}}
    - {label: rule_cone, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: cone}}
    - {label: rule_pdf, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: pdf}}
    - {label: rule_fixed, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: fixed}}
  baseline: rule_camera
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, per_bounce, ratio, timing]
    delta_metrics: [err_pct, relmse]
    ratio_metrics: [pool_hit_pct_b1, pool_collisions]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary]
  carries_out: [pt.level_rule]
  carry_rules:
    pt.level_rule: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
