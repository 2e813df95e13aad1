# @package _global_
# Step 19 — pathtracing.md §6 (19–24, multilevel PT DI canonical).  pt with vanilla NEE at every vertex,
# one light sampler per variant; the primary-DI row (pt.di_primary = restir_3d) is listed as skipped
# until a DI variant can run at x_1 inside a path.  Errors are against reference(b).
step:
  id: 19
  title: "PT DI: the light sampler inside a path"
  question: >-
    Which light sampler at secondary vertices, and what does the primary DI variant buy inside a path?
  variants:
    - {label: pt_power, integrator: pt, sampler: power}
    - {label: pt_bvh, integrator: pt, sampler: light_bvh}
    - {label: pt_mipmap, integrator: pt, sampler: pdf_mipmap}
    - {label: pt_bvh_restir3d, integrator: pt, sampler: light_bvh, params: {pt.di_primary: restir_3d}}
  baseline: pt_power
  sweep:
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, per_bounce, timing]
    delta_metrics: [err_pct, relmse]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: [sampler]
  carry_rules:
    sampler: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
