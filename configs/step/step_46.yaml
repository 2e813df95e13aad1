# @package _global_
# Step 46 — pathtracing.md §4.4, §6.  World-space spatial neighbours (restir_pt.neighbour_source = cell: k_world
# pixels whose primary hit lies in the pixel's jittered grid cell of ~restir_pt.cell_px pixels) against the
# screen-space disc (the carried neighbours / radius), k_world swept (traced: one compile per scene and source;
# screen rows ignore it and render once).  Deviation from the spec: the cell "pool" is this frame's pixels (every
# pixel a writer, no 32-slot cap, nothing kept across frames), so there is no pool-hit or pool-memory column;
# shift fail % and rays/px are the ratio columns.
step:
  id: 46
  title: "ReSTIR PT: world-space neighbours"
  question: >-
    Do world-space neighbours from the grid beat screen-space ones at equal shifts?
  variants:
    - {label: screen, integrator: restir_pt, sampler: power, params: {pt.bounces: 4, restir_pt.neighbour_source: screen}}
    - {label: cell, integrator: restir_pt, sampler: power, params: {pt.bounces: 4, restir_pt.neighbour_source: cell, restir_pt.max_neighbours: 8}}
  baseline: screen
  sweep:
    restir_pt.k_world: [2, 4, 8]
  tables:
    kinds: [metrics, delta, ratio, equal_time, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    ratio_metrics: [rpt_shift_fail_pct, rays_per_px]
    equal_time_metric: relmse
  carries_in: [sampler, restir_pt.shift, restir_pt.rc_roughness, restir_pt.rc_distance, restir_pt.spatial_mis, restir_pt.temporal_mis, restir_pt.neighbours, restir_pt.radius, restir_pt.m_cap]
  carries_out: [restir_pt.neighbour_source, restir_pt.k_world]
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 16
