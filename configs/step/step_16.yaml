# @package _global_
# Step 16 — BISTRO_CT: the four ct x vt corners on the Bistro scenes (viscache.md §4); "identical"
# compares each corner's image and counter hashes with the (ct 2, vt 0.01) corner's.
step:
  id: 16
  title: "ct x vt corners (BISTRO_CT)"
  question: >-
    Is art5 bit-identical across the ct x vt corners on Bistro, and why?
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: ct2_vt0.01, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.vt: 0.01}}
    - {label: ct2_vt0.3, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.vt: 0.3}}
    - {label: ct8_vt0.01, integrator: restir_3d, features: [viscache], params: {viscache.ct: 8.0, viscache.vt: 0.01}}
    - {label: ct8_vt0.3, integrator: restir_3d, features: [viscache], params: {viscache.ct: 8.0, viscache.vt: 0.3}}
  baseline: cache_off
  sweep: {}
  tables:
    kinds: [metrics, identical, cache, delta]
    delta_metrics: [art5, rmse]
    identical_to: ct2_vt0.01
  carries_in: []
  carries_out: []
scene: [bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
