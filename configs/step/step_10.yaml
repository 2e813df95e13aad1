# @package _global_
# Step 10 — parameter parity with RTXDI (the notebook's F17P24 tables).  "Ours" is the canonical
# cell-pool restir variant available here (restir_2d; restir_3d replaces it when it lands).
step:
  id: 10
  title: "Parameter parity with RTXDI"
  question: >-
    Which RTXDI options still differ from ours, and what does each difference cost (err%, art5, rmse)?
  variants:
    - {label: rtxdi_falcor, integrator: rtxdi_falcor}
    - {label: restir_2d, integrator: restir_2d}
    - {label: restir_2d_spatial5, integrator: restir_2d, params: {restir.spatial.iterations: 5}}
  baseline: rtxdi_falcor
  sweep: {}
  tables:
    kinds: [parity, delta, timing]
  carries_in: [restir.bias_correction]
  carries_out: [restir.spatial.iterations]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4]
seeds: 3
warmup: 16
