# @package _global_
# Step 17 — pathtracing.md §6.  pt_bvh is the added control (the sampler without the cache); the cache
# variants answer the NEE shadow ray at every path vertex (pt.vis_secondary: readwrite: x_{j>=2} train it too).
step:
  id: 17
  title: "Multibounce taxonomy"
  question: >-
    Scene class x bounce depth: rays, OkLab err, psnr, relmse with and without the cache.
  variants:
    - {label: pt_vanilla, integrator: pt, sampler: power}
    - {label: pt_bvh, integrator: pt, sampler: light_bvh}
    - {label: pt_cache_cv, integrator: pt, sampler: light_bvh, features: [viscache], params: {viscache.mode: cv_rr, pt.vis_secondary: readwrite}}
    - {label: pt_cache_skip, integrator: pt, sampler: light_bvh, features: [viscache], params: {viscache.mode: skip, pt.vis_secondary: readwrite}}
  baseline: pt_vanilla
  sweep: 
    pt.bounces: [0, 1, 4]
  tables:
    kinds: [per_bounce, delta, ratio, equal_time]
    delta_metrics: [err_pct, psnr, relmse]
    ratio_metrics: [rays_per_px, rays_traced_pct]
  carries_in: [viscache.ct, viscache.vt]
  carries_out: []
scene: [sponza, bistro_interior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
