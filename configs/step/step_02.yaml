# @package _global_
# Step 02 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 2
  title: "RTXDI baseline"
  question: >-
    How does RTXDI-style ReSTIR DI (both presets) compare with vanilla NEE?
  variants:
    - {label: vanilla, integrator: vanilla, sampler: power}
    - {label: rtxdi_falcor, integrator: rtxdi_falcor}
    - {label: rtxdi_library, integrator: rtxdi_library}
  baseline: vanilla
  sweep: {}
  tables:
    kinds: [delta, ratio, timing, equal_time]
  carries_in: []
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
