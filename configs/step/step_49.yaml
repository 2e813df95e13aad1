# @package _global_
# Step 49 — pathtracing.md §5, §6.  Bidirectional path tracing against the unidirectional path tracer at equal b and
# equal time: bdpt (one light subpath per pixel, power-sampled lights, s = 0 / NEE / connections, pbrt-v4's MIS with
# bdpt.mis_beta 1 = balance, 2 = power; light tracing off, and bdpt_lt with it: the t = 1 strategies splatted), pt with vanilla NEE and the power sampler (the baseline)
# and the canonical multibounce pt of step 40 (the carries).  bdpt shares pt.bounces with pt, so both are scored
# against the converged pt reference of their b.  The spec's "pt.mis_beta" sweep is bdpt.mis_beta here (pt has no
# traced MIS exponent; its NEE / BSDF MIS is the power heuristic): pt rows ignore it and render once per b.
step:
  id: 49
  title: "BDPT vs unidirectional pt at equal time"
  question: >-
    Where does BDPT beat unidirectional pt at equal time?
  variants:
    - {label: bdpt, integrator: bdpt}
    - {label: bdpt_lt, integrator: bdpt, params: {bdpt.light_tracing: true}}
    - {label: pt_power, integrator: pt, sampler: power, params: {pt.rr: false}}
    - {label: pt_canonical_40, integrator: pt, features: [viscache]}
  baseline: pt_power
  sweep:
    pt.bounces: [2, 4]
    bdpt.mis_beta: [1, 2]
  tables:
    kinds: [metrics, delta, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.start, pt.cv.alpha, pt.cv.kappa, pt.cv.mode]
  carries_out: []
scene: [cornell_1al, cornell_3al, sponza, bistro_interior]
spp: [4, 16]
seeds: 3
warmup: 16
