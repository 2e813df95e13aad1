# @package _global_
# Step 45 — pathtracing.md §4.4, §6.  How much reuse: spatial neighbours K, the disc radius and the temporal history
# cap (all traced: one compile per scene), at equal time against the default 3 / 20 / 20.
step:
  id: 45
  title: "ReSTIR PT: how much reuse"
  question: >-
    How much reuse?
  variants:
    - {label: restir_pt, integrator: restir_pt, sampler: power, params: {pt.bounces: 4}}
  baseline: restir_pt
  sweep:
    restir_pt.neighbours: [1, 3, 6]
    restir_pt.radius: [10, 20, 30]
    restir_pt.m_cap: [5, 20]
  tables:
    kinds: [metrics, delta, equal_time, timing]
    delta_metrics: [relmse, err_pct]
    equal_time_metric: relmse
  carries_in: [sampler, restir_pt.shift, restir_pt.rc_roughness, restir_pt.rc_distance, restir_pt.spatial_mis, restir_pt.temporal_mis]
  carries_out: [restir_pt.neighbours, restir_pt.radius, restir_pt.m_cap]
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 16
