# @package _global_
# Step 50 — pathtracing.md §5 (interplay with the caches), §6.  What the light-vertex cache adds to bdpt: every light
# vertex y_1 ... y_b of the frame's N light paths is a cache entry; each camera vertex resamples bdpt.k_lvc entries
# (RIS, target: the unshadowed connection) and traces one more connection, which shares each connection strategy's
# MIS weight with the pixel's own connection (bdpt.lvc_share 0.5).  Two scopes: `cell` (the spec's light-vertex
# cells: entries keyed by their grid cell, read by the camera vertex's own cell, level from a 16 px footprint) and
# `scene` (one key: the whole cache, Davidovic et al. 2014's light vertex cache) as the control that separates the
# resampling from the cells.  The spec's third variant, the visibility cache answering the connections' shadow rays
# in cv_rr mode, is declared (bdpt.connection_vis) but not implemented: the ladder lists it as skipped.
step:
  id: 50
  title: "What the caches add to BDPT"
  question: >-
    What do the caches add to BDPT?
  variants:
    - {label: bdpt, integrator: bdpt}
    - {label: bdpt_lvc_cell, integrator: bdpt, params: {bdpt.lvc: cell}}
    - {label: bdpt_lvc_scene, integrator: bdpt, params: {bdpt.lvc: scene}}
    - {label: bdpt_lvc_cell_cv, integrator: bdpt, params: {bdpt.lvc: cell, bdpt.connection_vis: cv_rr}}
  baseline: bdpt
  sweep:
    pt.bounces: [4]
    bdpt.k_lvc: [1, 4, 8]
  tables:
    kinds: [metrics, delta, ratio, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    ratio_metrics: [shadow_rays_per_px, rays_per_px]
    equal_time_metric: relmse
  carries_in: []
  carries_out: []
scene: [cornell_1al, cornell_3al, sponza, bistro_interior]
spp: [4, 16]
seeds: 3
warmup: 16
