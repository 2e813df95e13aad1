# @package _global_
# Step 03 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 3
  title: "restir_2d (pixel reservoir + screen tile pool)"
  question: >-
    Does the screen-space tile pool reproduce RTXDI?
  variants:
    - {label: rtxdi_falcor, integrator: rtxdi_falcor}
    - {label: restir_2d, integrator: restir_2d}
  baseline: rtxdi_falcor
  sweep: {}
  tables:
    kinds: [delta, ratio, timing, equal_time]
  carries_in: []
  carries_out: []
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
