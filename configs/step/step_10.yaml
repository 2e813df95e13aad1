# @package _global_
# Step 10 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 10
  title: "Parameter parity with RTXDI"
  question: >-
    Which RTXDI options still differ from ours, and what do they cost?
  variants:
    - {label: rtxdi_falcor, integrator: rtxdi_falcor, sampler: light_bvh}
    - {label: restir_3d, integrator: restir_3d, sampler: light_bvh}
    - {label: restir_3d_spatial5, integrator: restir_3d, sampler: light_bvh, params: {restir.spatial.iterations: 5}}
  baseline: rtxdi_falcor
  sweep: {}
  tables:
    kinds: [delta, timing]
  carries_in: [restir.bias_correction]
  carries_out: [restir.spatial.iterations]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4]
seeds: 3
warmup: 16
