"""Lane compaction in the path tracer (``pt.compact``, pathtracing.md §1.5; T4's compaction invariance).

With compaction the live lanes are partitioned to the front whenever they fit the next static size and later
vertices run on that prefix; every random number is its pixel's (``rng.lanes``), pool writers are tie-broken by
pixel, and the radiance goes back to pixel order at the end.  So the paths are the same: every counter, the
per-vertex table and the cell pool (secondary writers included) are identical.  The image agrees to a few ulps,
not to the bit: XLA contracts a*b + c into FMAs within a fusion, and a prefix's fusions are not the full
array's (observed: at most 4 ulps on 17 of 3072 values over 4 frames; the bound below is 16 ulps).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import knobs as K
from restirjax import render
from restirjax.accel import build_accel
from restirjax.integrators.pt import VERTEX_FIELDS, compaction_sizes
from restirjax.scene import load_scene

RES, FRAMES = 16, 4
ULPS = 16  # FMA contraction differs between the two layouts' fusions (see the module docstring)
ULPS_CV = 64  # the same, with the radiance CV's term (measured 32)


def _run(kv):
    c = K.configure("pt", kv, RES, RES, seed=0)
    sc = render.prepare(load_scene("cornell_3al"), c.cfg)
    accel = build_accel(sc)
    st = render.init_state(c.cfg, sc)
    imgs, stats = [], []
    for i in range(FRAMES):
        st, L, s = render.frame(c.cfg, sc, accel, st, c.params, jnp.uint32(i))
        imgs.append(np.asarray(L))
        stats.append(jax.device_get(s))
    return np.stack(imgs), stats, jax.device_get(st)


def test_compaction_sizes():
    assert compaction_sizes(256, 4) == (256, 64, 16, 4)
    assert compaction_sizes(1920 * 1080, 8192) == (2073600, 518400, 129600, 32400)
    assert compaction_sizes(100, 30) == (100,) and compaction_sizes(100, 25) == (100, 25)


@pytest.mark.slow  # ~1 min CPU: three configurations, each compiled with and without compaction
@pytest.mark.parametrize("kv", [
    {},  # vanilla NEE + MIS at every vertex
    {"pt.di_secondary": "ris"},
    {"pt.di_secondary": "pool", "pt.pool_write_depth": 0, "pt.write_levels": 1},  # secondary writers too
    # the radiance CV (its cells, draws and records travel with the lanes); measured: 131 lanes ended at x_2,
    # cells identical, the image 32 ulps apart (one more FMA site: the CV term): ULPS_CV
    {"pt.cv.mode": "rad", "pt.cv.n_min": 1, "pt.cv.kappa": 0.5},
])
def test_T4_compaction_changes_no_path(kv):
    kv = {"pt.bounces": 4, "pt.rr_start": 2, **kv}
    a_img, a_stats, a_state = _run(kv)
    b_img, b_stats, b_state = _run({**kv, "pt.compact": True, "pt.compact_min_lanes": 4})
    for sa, sb in zip(a_stats, b_stats):
        for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
            assert np.array_equal(x, y)
    for x, y in zip(jax.tree.leaves(a_state), jax.tree.leaves(b_state)):
        assert np.array_equal(x, y)
    ulps = np.abs(a_img.view(np.int32).astype(np.int64) - b_img.view(np.int32).astype(np.int64))
    assert ulps.max() <= (ULPS_CV if "pt.cv.mode" in kv else ULPS), int(ulps.max())
    alive = np.asarray(a_stats[-1].pt_vertex)[VERTEX_FIELDS.index("alive")]
    assert alive[1:].min() <= 64 < RES * RES, alive  # the lanes did fit a smaller size: a partition ran


def test_compaction_with_the_cache_at_secondary_vertices_is_refused():
    with pytest.raises(K.KnobError) as e:
        K.configure("pt", {"pt.compact": True, "pt.vis_secondary": "readwrite"}, 8, 8, features=("viscache",))
    assert e.value.key == "pt.compact"
