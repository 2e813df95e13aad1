# @package _global_
# Step 11 — bias-correction modes and the boiling filter, on the RTXDI baseline (rtxdi_falcor).
# The cell-pool restir variant joins this step when it lands (issue: restir_3d).
step:
  id: 11
  title: "Bias correction and boiling filter"
  question: >-
    Bias (signed mean error, bias%) and noise per bias-correction mode (off / basic / pairwise /
    raytraced), with the boiling filter off and at RTXDI's 0.2.
  variants:
    - {label: bias_basic, integrator: rtxdi_falcor, params: {restir.bias_correction: "basic"}}
    - {label: bias_off, integrator: rtxdi_falcor, params: {restir.bias_correction: "off"}}
    - {label: bias_pairwise, integrator: rtxdi_falcor, params: {restir.bias_correction: "pairwise"}}
    - {label: bias_raytraced, integrator: rtxdi_falcor, params: {restir.bias_correction: "raytraced"}}
  baseline: bias_basic
  sweep:
    restir.boiling_filter: [0.0, 0.2]
  tables:
    kinds: [metrics, delta, timing]
    delta_metrics: [err_pct, bias_pct, rmse]
  carries_in: []
  carries_out: [restir.bias_correction]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
