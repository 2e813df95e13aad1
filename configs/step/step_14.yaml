# @package _global_
# Step 14 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 14
  title: "ct and trust gates (SPONZA_CT)"
  question: >-
    Is ct the bottleneck (bit-identical under gate sweeps)?
  variants:
    - {label: cache_off, integrator: restir_3d}
    - {label: cache_on, integrator: restir_3d, features: [viscache]}
  baseline: cache_off
  sweep: 
    viscache.ct: [2, 4, 8]
  tables:
    kinds: [metrics, delta, timing]
  carries_in: [viscache.vt]
  carries_out: [viscache.ct]
scene: [sponza]
spp: [4, 16]
seeds: 3
warmup: 16
