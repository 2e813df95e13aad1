# @package _global_
# Step 43 — pathtracing.md §4.3, §6.  The hybrid's reconnection criteria: rough(x) <=> mat_specular <= 0.5 or
# mat_roughness >= restir_pt.rc_roughness, and the shortest reconnectable edge d_rc = restir_pt.rc_distance x scene
# scale (both traced: one compile per scene).  The k_rc histogram is folded to its reconnect share: rc% (shifts whose
# base path has a reconnection vertex; the rest replay the whole path) beside shift fail %.
step:
  id: 43
  title: "ReSTIR PT: reconnection criteria"
  question: >-
    Which reconnection criteria?
  variants:
    - {label: hybrid, integrator: restir_pt, sampler: power, params: {restir_pt.shift: hybrid, pt.bounces: 4}}
  baseline: hybrid
  sweep:
    restir_pt.rc_roughness: [0.05, 0.1, 0.2, 0.4]
    restir_pt.rc_distance: [0.001, 0.0025, 0.01]
  tables:
    kinds: [metrics, delta, ratio]
    delta_metrics: [relmse, err_pct, bias_pct]
    ratio_metrics: [rpt_shift_fail_pct, rpt_rc_pct]
  carries_in: [sampler]
  carries_out: [restir_pt.rc_roughness, restir_pt.rc_distance]
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al, cornell_glossy]
spp: [4, 16]
seeds: 3
warmup: 16
