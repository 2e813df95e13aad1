# @package _global_
# Step 09 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 9
  title: "Canonical restir vs RTXDI on the matrix"
  question: >-
    The headline: wins / parities / trails at x4 against RTXDI.
  variants:
    - {label: vanilla, integrator: vanilla, sampler: power}
    - {label: rtxdi_falcor, integrator: rtxdi_falcor}
    - {label: restir_3d, integrator: restir_3d}
  baseline: rtxdi_falcor
  sweep: {}
  tables:
    kinds: [delta, ratio, timing, equal_time]
  carries_in: [pool.m_cap, restir.m_cap, main.sampler]
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
