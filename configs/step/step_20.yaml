# @package _global_
# Step 20 — pathtracing.md §6 (19–24).  The DI estimator at secondary vertices x_j, j >= 2: vanilla NEE,
# fresh K-candidate RIS (di_mis none, the spec's row, and proxy: power-heuristic MIS with the BSDF ray),
# and the primary-written cell pool (listed as skipped until it exists).  pt.n_local_secondary is consumed
# only by the RIS rows (the vanilla row renders once per b).  The light sampler is step 19's carry.
step:
  id: 20
  title: "PT DI: resampling at secondary vertices"
  question: >-
    Does resampling from the primary-written pool pay at secondary vertices?
  variants:
    - {label: di_vanilla, integrator: pt, params: {pt.di_secondary: vanilla}}
    - {label: di_ris, integrator: pt, params: {pt.di_secondary: ris, pt.di_mis: none}}
    - {label: di_ris_proxy, integrator: pt, params: {pt.di_secondary: ris, pt.di_mis: proxy}}
    - {label: di_pool, integrator: pt, params: {pt.di_secondary: pool}}
  baseline: di_vanilla
  sweep:
    pt.n_local_secondary: [1, 4, 8]
    pt.bounces: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, per_bounce, timing, equal_time]
    delta_metrics: [err_pct, relmse]
    ratio_metrics: [rays_per_px]
  carries_in: [sampler, viscache.ct, viscache.vt]
  carries_out: [pt.di_secondary, pt.n_local_secondary]
  carry_rules:
    pt.di_secondary: {metric: err_pct, spp: 16, pick: best}
    pt.n_local_secondary: {metric: err_pct, spp: 16, pick: smallest_at_parity, variants: [di_ris, di_ris_proxy]}
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
