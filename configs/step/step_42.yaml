# @package _global_
# Step 42 — pathtracing.md §4.3, §6.  Which shift mapping: reconnection (y_2 = x_2), random replay (every vertex
# re-traced with the base path's numbers, |J| = 1) or the hybrid (replay to the first rough pair, then reconnect),
# each a static restir_pt.shift, at b = 2 and 4; cornell_glossy (GGX floor and box) is where they differ.
step:
  id: 42
  title: "ReSTIR PT: the shift mapping"
  question: >-
    Which shift mapping?
  variants:
    - {label: reconnection, integrator: restir_pt, sampler: power, params: {restir_pt.shift: reconnection}}
    - {label: replay, integrator: restir_pt, sampler: power, params: {restir_pt.shift: replay}}
    - {label: hybrid, integrator: restir_pt, sampler: power, params: {restir_pt.shift: hybrid}}
  baseline: hybrid
  sweep:
    pt.bounces: [2, 4]
  tables:
    kinds: [metrics, delta, ratio, timing]
    delta_metrics: [relmse, err_pct, bias_pct]
    ratio_metrics: [rpt_shift_fail_pct, rpt_rc_pct, rays_per_px]
  carries_in: [sampler]
  carries_out: [restir_pt.shift]
  carry_rules:
    restir_pt.shift: {metric: relmse, spp: 16, pick: best}
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al, cornell_glossy]
spp: [4, 16]
seeds: 3
warmup: 16
