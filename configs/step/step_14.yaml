# @package _global_
# Step 14 — SPONZA_CT: ct and the trust gates (viscache.md §1.6, §4).  R (vt 0, gates off, ct 2,
# diagnostics on) gives the mixed-key margin m; a gate row at ct 2 is predicted bit-identical to R
# whenever its vt < m (viscache.md §1.6).  The gate rows run at the carried vt (the operating point, as
# the notebook's); "identical to R" and "identical to ct2" (the same vt, no gate) compare image and
# counter hashes.
step:
  id: 14
  title: "ct and trust gates (SPONZA_CT)"
  question: >-
    Is ct the bottleneck (bit-identical under gate sweeps)?
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: R, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.vt: 0.0}}
    - {label: ct2, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0}}
    - {label: ct4, integrator: restir_3d, features: [viscache], params: {viscache.ct: 4.0}}
    - {label: ct8, integrator: restir_3d, features: [viscache], params: {viscache.ct: 8.0}}
    - {label: vt_0.01, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.vt: 0.01}}
    - {label: se_0.05, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.se: 0.05}}
    - {label: se_0.1, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.se: 0.1}}
    - {label: fd_4, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.fd: 4}}
    - {label: fd_16, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.fd: 16}}
    - {label: cwf_0.25, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.cwf: 0.25}}
    - {label: cwf_0.5, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.cwf: 0.5}}
    - {label: posb_1, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.posb_quant: 1}}
    - {label: posb_2, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.posb_quant: 2}}
    - {label: bayer, integrator: restir_3d, features: [viscache], params: {viscache.ct: 2.0, viscache.writers: bayer}}
  baseline: cache_off
  sweep: {}
  tables:
    kinds: [metrics, delta, identical, cache, timing]
    delta_metrics: [art5, err_pct, rmse]
    identical_to: [R, ct2]
  carries_in: [viscache.vt]
  carries_out: [viscache.ct]
  carry_rules:
    viscache.ct: {metric: art5, spp: 4, pick: smallest_at_parity, variants: [ct2, ct4, ct8]}
scene: [sponza]
spp: [4, 16]
seeds: 3
warmup: 64  # a world-space cache reaches steady state (lab notebook: timing needs 64+ warm-up frames)
