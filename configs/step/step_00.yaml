# @package _global_
# Step 00 — the baseline everything else is judged against: vanilla NEE (power sampler) on the
# seven-scene matrix at x1/x4/x16, with the references built and cached.
step:
  id: 0
  title: "Baseline: vanilla NEE on the matrix, references built"
  question: >-
    What do err%, art5, rmse, relmse, psnr and flip of plain next-event estimation look like on the
    matrix at x1/x4/x16, and what does a frame cost (ms, rays)?
  variants:
    - {label: vanilla, integrator: vanilla, sampler: power}
  baseline: reference
  tables:
    kinds: [metrics, timing, equal_time]
  carries_in: []
  carries_out: []
  allow_partial: true
  allow_nonfinite: false
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [1, 4, 16]
seeds: 3
warmup: 16
