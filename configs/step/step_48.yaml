# @package _global_
# Step 48 — pathtracing.md §4, §6.  Canonical ReSTIR PT (the 41-47 carries; max_neighbours 8 so that any carried
# k_world fits) on the matrix against the
# canonical pt of step 40 and pt with RTXDI (rtxdi_falcor) as the DI at x_1, at b = 4 and 8.
step:
  id: 48
  title: "ReSTIR PT: the canonical on the matrix"
  question: >-
    Canonical ReSTIR PT on the matrix
  variants:
    - {label: restir_pt_48, integrator: restir_pt, sampler: power, params: {restir_pt.max_neighbours: 8}}
    - {label: pt_canonical_40, integrator: pt, features: [viscache]}
    - {label: pt_rtxdi, integrator: pt, params: {pt.di_primary: rtxdi_falcor}}
  baseline: pt_canonical_40
  sweep:
    pt.bounces: [4, 8]
  tables:
    kinds: [metrics, delta, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    equal_time_metric: relmse
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth, pt.rr_start, pt.rr_pmax, viscache.mode, viscache.q_min, pt.cv.start, pt.cv.alpha, pt.cv.kappa, pt.cv.mode, restir_pt.shift, restir_pt.rc_roughness, restir_pt.rc_distance, restir_pt.spatial_mis, restir_pt.temporal_mis, restir_pt.neighbours, restir_pt.radius, restir_pt.m_cap, restir_pt.neighbour_source, restir_pt.k_world, restir_pt.suffix_reuse, restir_pt.k_suffix]
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64
