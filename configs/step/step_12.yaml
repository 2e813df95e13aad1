# @package _global_
# Step 12 — the visibility cache on DI (viscache.md §4).  Baseline rows run the same restir_3d without
# the cache; cache_on is the notebook's default (skip, ct 2, vt 0.1, cell4x4), cache_cv the unbiased mode.
step:
  id: 12
  title: "Visibility cache on DI"
  question: >-
    What does the cache save in rays, and what does it cost in quality?
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache],
       params: {viscache.mode: skip, viscache.ct: 2.0, viscache.vt: 0.1, viscache.footprint_px: 4.0}}
    - {label: cache_cv, integrator: restir_3d, features: [viscache], params: {viscache.mode: cv_rr}}
  baseline: cache_off
  sweep: {}
  tables:
    kinds: [delta, ratio, cache, timing, equal_time]
    delta_metrics: [err_pct, art5, rmse]
    ratio_metrics: [rays_traced_pct, vc_traced_pct]
  carries_in: []
  carries_out: [viscache.ct, viscache.vt]
  carry_rules:
    viscache.ct: {from: cache_on}
    viscache.vt: {from: cache_on}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
