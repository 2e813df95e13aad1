# @package _global_
# Step 11 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 11
  title: "Bias correction and boiling filter"
  question: >-
    Bias (mean error sign) and noise per bias-correction mode.
  variants:
    - {label: bias_basic, integrator: restir_3d, sampler: light_bvh, params: {restir.bias_correction: "basic"}}
    - {label: bias_off, integrator: restir_3d, sampler: light_bvh, params: {restir.bias_correction: "off"}}
    - {label: bias_pairwise, integrator: restir_3d, sampler: light_bvh, params: {restir.bias_correction: "pairwise"}}
    - {label: bias_raytraced, integrator: restir_3d, sampler: light_bvh, params: {restir.bias_correction: "raytraced"}}
  baseline: bias_basic
  sweep: 
    restir.boiling_filter: [0.0, 0.2]
  tables:
    kinds: [delta, timing]
  carries_in: []
  carries_out: [restir.bias_correction]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
