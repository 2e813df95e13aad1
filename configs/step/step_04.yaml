# @package _global_
# Step 04 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 4
  title: "restir_3d cell pool; structural equivalence"
  question: >-
    Is restir_3d at one-screen-tile footprint equal to restir_2d within noise?
  variants:
    - {label: restir_2d, integrator: restir_2d}
    - {label: restir_3d, integrator: restir_3d}
  baseline: restir_2d
  sweep: 
    pool.slots_per_cell: [64, 128, 256]
  tables:
    kinds: [delta, timing]
  carries_in: [pool.slots_per_cell]
  carries_out: [pool.slots_per_cell]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4]
seeds: 3
warmup: 16
