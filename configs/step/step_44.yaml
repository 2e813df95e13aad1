# @package _global_
# Step 44 — pathtracing.md §4.4, §6.  The resampling MIS of each pass (static): spatial pairwise (2K shifts), talbot
# (K^2 + K shifts) or constant 1/M (the labelled biased switch: bias_pct is its verdict), temporal talbot or
# pairwise; the shift and criteria are 42-43's carries.
step:
  id: 44
  title: "ReSTIR PT: resampling MIS"
  question: >-
    Which resampling MIS?
  variants:
    - {label: sp_pairwise, integrator: restir_pt, sampler: power, params: {restir_pt.spatial_mis: pairwise, restir_pt.temporal_mis: talbot, pt.bounces: 4}}
    - {label: sp_talbot, integrator: restir_pt, sampler: power, params: {restir_pt.spatial_mis: talbot, restir_pt.temporal_mis: talbot, pt.bounces: 4}}
    - {label: sp_constant, integrator: restir_pt, sampler: power, params: {restir_pt.spatial_mis: constant, restir_pt.temporal_mis: talbot, pt.bounces: 4}}
    - {label: tp_pairwise, integrator: restir_pt, sampler: power, params: {restir_pt.spatial_mis: pairwise, restir_pt.temporal_mis: pairwise, pt.bounces: 4}}
  baseline: sp_pairwise
  tables:
    kinds: [metrics, delta, timing]
    delta_metrics: [bias_pct, relmse, err_pct]
  carries_in: [sampler, restir_pt.shift, restir_pt.rc_roughness, restir_pt.rc_distance]
  carries_out: [restir_pt.spatial_mis, restir_pt.temporal_mis]
  carry_rules:
    restir_pt.spatial_mis: {metric: relmse, spp: 16, pick: best, bias_parity_with: sp_pairwise}
    restir_pt.temporal_mis: {metric: relmse, spp: 16, pick: best, bias_parity_with: sp_pairwise}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 16
