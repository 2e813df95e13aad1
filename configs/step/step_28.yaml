# @package _global_
# Step 28 — pathtracing.md §3.1 item 6, §6 (25–32).  Slot ageing without reprojection: secondary vertices read
# only slots written at most pt.pool_max_age frames ago (0 = any age, the baseline), on the canonical of step 26.
# One row per age, so the delta table compares each age with "never" at the same b.  The spec crosses this with a
# moving camera (camera_orbit 0 / 1); camera_orbit is not a ladder knob yet (a moving camera's accumulated image
# needs a reference rendered along the same camera path, which the reference cache does not make), so every row
# here has a static camera: ageing can only discard history, and the step measures what that costs.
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
