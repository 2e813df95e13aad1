# @package _global_
# Step 08 — see LADDER.md.  Runs once its variants are implemented (python -m ladder --list).
step:
  id: 8
  title: "History cap"
  question: >-
    wsMCap (pool.m_cap: the cell-pool variant's pixel-reservoir history cap) 5 vs 20; RTXDI's own
    maxHistoryLength (restir.m_cap) is the rtxdi presets' knob (steps 10, 11).  Pool slots hold
    single fresh winners (M = 1), so there is no separate slot cap.
  variants:
    - {label: restir_3d, integrator: restir_3d}
  baseline: restir_3d
  sweep: 
    pool.m_cap: [5, 20]
  tables:
    kinds: [metrics, timing]
  carries_in: [main.sampler]
  carries_out: [pool.m_cap]
scene: [cornell_1al, cornell_1pl, cornell_3al, cornell_32pl, sponza, bistro_interior, bistro_exterior]
spp: [4, 16]
seeds: 3
warmup: 16
