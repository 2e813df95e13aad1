# @package _global_
# Step 13 — SPONZA_VT: the band half-width vt against every metric family (viscache.md §4).
step:
  id: 13
  title: "vt sweep (SPONZA_VT)"
  question: >-
    Per-metric vt optima; art5 vs rmse anti-correlation; SPP dependence.
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_off
  sweep:
    viscache.vt: [0.001, 0.01, 0.1, 0.3]
  tables:
    kinds: [metrics, delta, optimum, cache, timing]
    delta_metrics: [err_pct, art5, rmse, relmse]
    optimum_knobs: [viscache.vt]
  carries_in: [viscache.ct]
  carries_out: [viscache.vt]
  carry_rules:
    viscache.vt: {metric: err_pct, spp: 16, pick: best}
scene: [sponza]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
