# @package _global_
# Step 33 — pathtracing.md §6 (33–40).  Where each bounce's energy and cost go, per scene class: the WS-DI
# canonical (every 19–31 carry; the canonical_31 row of step 32) at b = 1 … 8, and pt.only_bounce = k rows (bounce k
# alone: the same paths and rays, only that bounce's terms kept).  A full row is scored against reference(b) and,
# new column, against reference(8) (reference.truncation_b: what stopping at b costs); a bounce-k row against the
# converged image of bounce k (keyed at b = k: its expectation is the same at every b >= k) and its energy% is its
# share of reference(b).  only_bounce > bounces combinations are not planned (that bounce is not rendered).
step:
  id: 33
  title: "Multibounce: energy and cost per bounce"
  question: >-
    How much does each bounce contribute and cost per scene class?
  variants:
    - {label: canonical_32, integrator: pt, features: [viscache]}
  baseline: reference
  sweep:
    pt.bounces: [1, 2, 3, 4, 6, 8]
    pt.only_bounce: [-1, 0, 1, 2, 3, 4, 5, 6, 7]
  tables:
    kinds: [per_bounce, metrics]
  carries_in: [sampler, pt.di_primary, pt.n_local_secondary, pt.level_rule, pt.level_bias, pt.c_pdf, pt.jitter, pt.level_dither, pt.write_levels, pt.read_fallback, pt.key_normal, pt.pool_write_depth, pt.k_pool_secondary, pt.pool_max_age, viscache.ct, viscache.vt, pt.di_secondary, pt.vis_secondary, viscache.pt_level_offset, pt.cache_depth]
  carries_out: []
reference:
  truncation_b: 8
scene: [sponza, bistro_interior, bistro_exterior, cornell_3al]
spp: [4, 16]
seeds: 3
warmup: 64
