# @package _global_
# Step 50 — pathtracing.md §5 (interplay with the caches), §6.  What the light-vertex cache adds to bdpt: every light
# vertex y_1 ... y_b of the frame's N light paths is a cache entry; each camera vertex resamples bdpt.k_lvc entries
# (RIS, target: the unshadowed connection) and traces one more connection, which shares each connection strategy's
# MIS weight with the pixel's own connection (bdpt.lvc_share 0.5).  Two scopes: `cell` (the spec's light-vertex
# cells: entries keyed by their grid cell, read by the camera vertex's own cell, level from a 16 px footprint) and
# `scene` (one key: the whole cache, Davidovic et al. 2014's light vertex cache) as the control that separates the
# resampling from the cells.  bdpt_lvc_cell_cv adds the visibility cache on every connection's shadow ray (own and
# cache connections; stage nee, keyed by the camera vertex's cell and the light vertex's bucket) in cv_rr mode
# (unbiased), with the carried ct / vt / q_min.  bdpt_cv_coarse (added: the visibility cache alone, no light-vertex
# cache) uses light buckets of 1 rad instead of 0.0625: at the default a connection's key (camera cell, light bucket
# of a random light vertex) rarely repeats enough to be trusted (session 13's first run: no shadow ray skipped).
step:
  id: 50
  title: "What the caches add to BDPT"
  question: >-
    What do the caches add to BDPT?
  variants:
    - {label: bdpt, integrator: bdpt}
    - {label: bdpt_lvc_cell, integrator: bdpt, params: {bdpt.lvc: cell}}
    - {label: bdpt_lvc_scene, integrator: bdpt, params: {bdpt.lvc: scene}}
    - {label: bdpt_lvc_cell_cv, integrator: bdpt, features: [viscache], params: {bdpt.lvc: cell, viscache.mode: cv_rr}}
    - {label: bdpt_cv_coarse, integrator: bdpt, features: [viscache], params: {viscache.mode: cv_rr, viscache.light_angle: 1.0}}
  baseline: bdpt
  sweep:
    pt.bounces: [4]
    bdpt.k_lvc: [1, 4, 8]
  tables:
    kinds: [metrics, delta, ratio, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    ratio_metrics: [shadow_rays_per_px, rays_per_px]
    equal_time_metric: relmse
  carries_in: [viscache.ct, viscache.vt, viscache.q_min]
  carries_out: []
scene: [cornell_1al, cornell_3al, sponza, bistro_interior]
spp: [4, 16]
seeds: 3
warmup: 16
