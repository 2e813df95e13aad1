# @package _global_
# Step 22 — pathtracing.md §2, §6.  The cell size at secondary vertices: pt.level_bias (one row per value, so the
# delta table compares each bias with bias 0 at the same scale) x the rule's scale.  The spec sweeps "the step-21
# rule" with c_pdf (or c_cone); this file fixes the rule to pdf, whose scale is c_pdf, so the step runs without
# step 21's carry (a sweep key no row consumes is an error, and c_pdf / c_cone are consumed only by their rule).
# For the cone rule, run it with the rows' pt.level_rule and the sweep key changed to cone / pt.c_cone.
step:
  id: 22
  title: "PT DI: the cell size at secondary vertices"
  question: >-
    Which cell size at secondary vertices?
  variants:
    - {label: bias_m1, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: pdf, pt.level_bias: -1.0}}
    - {label: bias_0, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: pdf, pt.level_bias: 0.0}}
    - {label: bias_1, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: pdf, pt.level_bias: 1.0}}
    - {label: bias_2, integrator: pt, params: {pt.di_secondary: pool, pt.level_rule: pdf, pt.level_bias: 2.0}}
  baseline: bias_0
  sweep:
    pt.c_pdf: [0.03, 0.1, 0.3]
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, per_bounce, timing]
    delta_metrics: [err_pct, relmse]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary]
  carries_out: [pt.level_bias, pt.c_pdf]
  carry_rules:
    pt.level_bias: {metric: err_pct, spp: 16, pick: best}
    pt.c_pdf: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
