# @package _global_
# Step 01 — emissive samplers under vanilla NEE.  The seed's check: PdfMipmap 1.116 % vs LightBVH
# 1.119 % / Power 1.126 % on Cornell_3AL x16 (all within noise).  light_bvh and pdf_mipmap are not
# implemented yet: with allow_partial (the default) the step runs the implemented subset and
# tables.md lists what was skipped and why; allow_partial=false refuses instead.
step:
  id: 1
  title: "Emissive samplers under vanilla NEE"
  question: >-
    Does the emissive sampler (uniform, power, light BVH, pdf mipmap) change vanilla NEE's error at
    equal spp and at equal time?  (Seed: 1.116 % / 1.119 % / 1.126 % on cornell_3al x16.)
  variants:
    - {label: uniform, integrator: vanilla, sampler: uniform}
    - {label: power, integrator: vanilla, sampler: power}
    - {label: light_bvh, integrator: vanilla, sampler: light_bvh}
    - {label: pdf_mipmap, integrator: vanilla, sampler: pdf_mipmap}
  baseline: power
  tables:
    kinds: [metrics, delta, ratio, timing, equal_time]
    delta_metrics: [err_pct, art5, rmse]
    ratio_metrics: [rays_traced_pct]
  carries_in: []
  carries_out: [main.sampler, pool.prepass_sampler]
  allow_partial: true
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
