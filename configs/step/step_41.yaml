# @package _global_
# Step 41 — pathtracing.md §4, §6.  GRIS path reuse (restir_pt: hybrid shift, temporal + one pairwise spatial round
# over 3 screen-space neighbours) against the canonical multibounce path tracer of step 40, both at b = 4 and scored
# against the converged pt reference of b = 4.  Deviation from the spec: restir_pt's DI at x_1 is vanilla NEE + MIS
# (not the step-32 canonical: restir_pt takes no ReSTIR DI variant at x_1 yet), and its paths use pt's vanilla NEE at
# every vertex with the power sampler and no Russian roulette (a shift needs a context-free light pmf and no
# prefix-dependent roulette: integrators/restir_pt.py).
step:
  id: 41
  title: "ReSTIR PT: what GRIS path reuse adds"
  question: >-
    What does GRIS path reuse add to the canonical pt?
  variants:
    - {label: restir_pt, integrator: restir_pt, sampler: power}
    - {label: pt_canonical_40, integrator: pt, features: [viscache]}
  baseline: pt_canonical_40
  sweep:
    pt.bounces: [4]
  tables:
    kinds: [metrics, delta, ratio, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    ratio_metrics: [rays_per_px, rpt_shift_fail_pct]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.start, pt.cv.alpha, pt.cv.kappa, pt.cv.mode]
  carries_out: []
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
