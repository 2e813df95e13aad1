# @package _global_
# Step 47 — pathtracing.md §4.4, §6.  Conditional suffix reuse at the secondary vertex (static
# restir_pt.suffix_reuse): with it on, the path reservoir keeps the length-3 paths (last edge from x_2) and the
# longer ones come from a per-frame pairwise GRIS at y_2 over the pixel's own suffix and restir_pt.k_suffix
# suffixes of other pixels whose x_2 lies in y_2's jittered world-space cell, reconnected y_2 -> x_3 (traced:
# one compile per scene and switch; off rows ignore k_suffix and render once).  Deviation from the spec: the suffix
# "pool" is this frame's secondary vertices (every pixel a writer, nothing kept across frames), as step 46's cells.
step:
  id: 47
  title: "ReSTIR PT: conditional suffix reuse"
  question: >-
    Does conditional suffix reuse at the secondary vertex help?
  variants:
    - {label: "off", integrator: restir_pt, sampler: power, params: {pt.bounces: 4, restir_pt.suffix_reuse: false}}
    - {label: suffix, integrator: restir_pt, sampler: power, params: {pt.bounces: 4, restir_pt.suffix_reuse: true}}
  baseline: "off"
  sweep:
    restir_pt.k_suffix: [1, 4]
  tables:
    kinds: [metrics, delta, ratio, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct, art5]
    ratio_metrics: [rpt_shift_fail_pct, rays_per_px]
    equal_time_metric: relmse
  carries_in: [sampler, restir_pt.shift, restir_pt.rc_roughness, restir_pt.rc_distance, restir_pt.spatial_mis, restir_pt.temporal_mis, restir_pt.neighbours, restir_pt.radius, restir_pt.m_cap, restir_pt.neighbour_source, restir_pt.k_world]
  carries_out: [restir_pt.suffix_reuse, restir_pt.k_suffix]
  carry_rules:
    restir_pt.suffix_reuse: {metric: relmse, spp: 16, pick: best, bias_parity_with: false}
    restir_pt.k_suffix: {metric: relmse, spp: 16, pick: smallest_at_parity, variants: [suffix]}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 16
