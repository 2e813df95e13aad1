# @package _global_
# Step 28 — pathtracing.md §3.1 item 6, §6 (25–32).  Slot ageing without reprojection: secondary vertices read
# only slots written at most pt.pool_max_age frames ago (0 = any age, the baseline), on the canonical of step 26.
# One row per age, so the delta table compares each age with "never" at the same b.  camera_orbit 1 moves the
# camera (a sway of 2 % of the scene size, period 32 frames); its rows accumulate only the frames at the home
# position (every 16th; the 15 between move the camera and feed the pool), so they are scored against the static
# reference while their pool saw cells the home view does not refresh.  A home-frame row costs 16 frames a sample.
step:
  id: 28
  title: "WS-DI at every vertex: slot ageing"
  question: >-
    How long may slots live without reprojection?
  variants:
    - {label: age_never, integrator: pt, params: {pt.di_secondary: pool, pt.pool_max_age: 0}}
    - {label: age_4, integrator: pt, params: {pt.di_secondary: pool, pt.pool_max_age: 4}}
    - {label: age_16, integrator: pt, params: {pt.di_secondary: pool, pt.pool_max_age: 16}}
    - {label: age_64, integrator: pt, params: {pt.di_secondary: pool, pt.pool_max_age: 64}}
  baseline: age_never
  sweep:
    pt.bounces: [1, 4]
    camera_orbit: [0.0, 1.0]
  tables:
    kinds: [metrics, delta, timing]
    delta_metrics: [err_pct, relmse, bias_pct]
  carries_in: [sampler, pt.di_primary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels,
               pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.n_local_secondary, pt.k_pool_secondary]
  carries_out: [pt.pool_max_age]
  carry_rules:
    pt.pool_max_age: {metric: err_pct, spp: 16, pick: best}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (pathtracing.md §6: 25–40)
