"""The visibility cache inside the path tracer ``pt`` (pathtracing.md §3.2, §3.4; viscache.md §3.4).

``pt`` hosts the cache at every path vertex: NEE shadow queries at x_1 (stage ``nee``, vertex 0, as vanilla)
and, with ``pt.vis_secondary`` read / readwrite, at x_2 ... x_{b+1} (vertex j - 1).  Properties:

1. ``viscache.mode = off`` with the feature is pt without it, bit for bit.
2. pt at b = 0 with the cache is vanilla with the same cache, bit for bit (radiance, every counter, the table).
3. cv_rr at b = 1 with every vertex cached (readwrite) is unbiased against pt without the cache (paired).
4. skip traces fewer shadow rays at x_2 once warm (the per-bounce counters).
5. Sweeping the traced viscache knobs recompiles nothing.
6. vis_secondary off / read / readwrite: read never writes from x_{j >= 2} (its table is off's, bitwise), while
   readwrite's table differs; read and readwrite answer queries at x_2 (vc_queries), off does not;
   viscache.pt_level_offset moves the keys at x_{j >= 2} only.
7. pt.cache_depth = 1 is vis_secondary = off (table, counters; radiance to rounding); at b = 1 depth 2 is
   depth 0 (every vertex), bit for bit.
8. RIS vertices (pt.di_secondary = ris) ask the cache too; a run repeats bit for bit.

Paired design (as test_viscache_render.py): the cache draws its trace decisions from its own RNG stage and
changes neither the path nor its throughput, so with the same seed the paths of a cached and an uncached
run are the same and the per-pixel difference is pure cache noise.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import render as R

from conftest import ALPHA
from test_viscache_render import (PRE_FIELDS, bits_equal, configure, image_mean_t, init_state, pixel_chi2_p,
                                  run, scene)

PT = {"pt.max_bounces": 2}  # a small static capacity (compiles faster than the default 8)


def run_pv(c, scene_name, frames):
    """``run`` plus the per-bounce counter table of each frame (numpy)."""
    sc, acc = scene(scene_name)
    sc = R.prepare(sc, c.cfg)
    st = init_state(c.cfg, sc)
    L, pv, stats, tables = [], [], [], []
    for i in range(frames):
        st, img, s = R.frame(c.cfg, sc, acc, st, c.params, jnp.uint32(i))
        L.append(np.asarray(img))
        pv.append(np.asarray(s.pt_vertex))
        stats.append({k: int(getattr(s, k)) for k in R.STAT_FIELDS})
        tables.append(None if st.viscache is None else {k: np.asarray(getattr(st.viscache, k))
                                                        for k in ("key", "S", "N", "t_dis")})
    return L, pv, stats, tables


def test_mode_off_is_pt_without_the_feature():
    """4 frames of cornell_3al 16², b = 1: ``viscache.mode=off`` (feature on) equals no feature bit for bit
    (radiance, every FrameStats field, the per-bounce table), and the config carries no cache."""
    kn = {**PT, "pt.bounces": 1}
    a = run_pv(configure("pt", kn, cache=False), "cornell_3al", 4)
    c = configure("pt", {**kn, "viscache.mode": "off"})
    assert not (c.cfg.viscache is not None and c.cfg.viscache.on)
    b = run_pv(c, "cornell_3al", 4)
    for i in range(4):
        assert bits_equal(a[0][i], b[0][i]), i
        assert np.array_equal(a[1][i], b[1][i]), i
        assert a[2][i] == b[2][i], i


@pytest.mark.parametrize("mode", ["skip", "cv_rr"])
def test_b0_with_cache_is_vanilla_with_cache(mode):
    """cornell_3al 16², 8 frames (the cache warms and answers): pt at b = 0 (max_bounces 2: the loop is
    compiled, its record rows carry nothing) equals vanilla with the same cache bit for bit: radiance, every
    FrameStats field and every table array after every frame."""
    kv = {"viscache.mode": mode}
    v = run(configure("vanilla", kv), "cornell_3al", 8)
    p = run(configure("pt", {**kv, **PT, "pt.bounces": 0, "pt.vis_secondary": "readwrite"}), "cornell_3al", 8)
    assert sum(s["vc_queries"] - s["vc_traced"] for s in v.stats) > 0  # the cache answered something
    for i in range(8):
        assert bits_equal(v.L[i], p.L[i]), i
        assert v.stats[i] == p.stats[i], (i, v.stats[i], p.stats[i])
        for k in v.tables[i]:
            assert bits_equal(v.tables[i][k], p.tables[i][k]), (i, k)


RES3, WARM3, FRAMES3, SEEDS3 = 16, 8, 16, 6


@pytest.mark.slow
@pytest.mark.stat(2)
@pytest.mark.parametrize("b", [1, 2])
def test_cv_rr_unbiased_against_pt_without_cache(b):
    """cornell_3al 16², b = 1 and 2 (T10: viscache.md's paired test extended to b = 2), RR off, every vertex
    cached (readwrite), warm-up 8, 16 measured frames, 6 seeds: paired differences (cv_rr - no cache) pass the
    image-mean Student t test (default q_min) and the per-pixel chi-square test (q_min 1/2), each at ALPHA (two
    statistical tests per b: false-alarm rate about 2 ALPHA).  The per-pixel test runs at q_min 1/2 for the reason
    of test_viscache_render's xfail: at the default 1/16 the rare (1 - 1/q)-weighted residuals make per-pixel z far
    from normal.  Measured (b = 0, a frozen warm table, 6 seeds): sum z²/dof stays 2.3-2.6 from 32 to 512 frames
    (a bias would grow it with the frame count), no lag-1...32 autocorrelation, and a per-pixel t over the 6 seeds'
    means rejects 1.2 % of pixels at 0.01.  Preconditions: the cache skipped rays at x_2 (cv_rr had something to
    do there) and vc_traced_pct <= 90.  Positive control, which must reject in the per-pixel test: skip/mean with
    vt = 0.5 (every booted key trusted; a frozen mean is biased)."""
    kn = {**PT, "pt.bounces": b, "pt.rr": False}
    off = [run_pv(configure("pt", kn, res=RES3, seed=21 + s, cache=False), "cornell_3al", WARM3 + FRAMES3)
           for s in range(SEEDS3)]

    def paired(knobs):
        d = np.zeros((SEEDS3, FRAMES3, RES3 * RES3))
        tr = q = saved2 = 0
        for s in range(SEEDS3):
            L, pv, st, _ = run_pv(configure("pt", {**kn, **knobs}, res=RES3, seed=21 + s), "cornell_3al",
                                  WARM3 + FRAMES3)
            for f in range(FRAMES3):
                assert np.all(np.isfinite(L[WARM3 + f]))
                d[s, f] = (L[WARM3 + f].astype(np.float64) - off[s][0][WARM3 + f]).mean(-1).reshape(-1)
                saved2 += int(off[s][1][WARM3 + f][1, 1] - pv[WARM3 + f][1, 1])  # shadow rays saved at x_2
            tr += sum(x["vc_traced"] for x in st[WARM3:])
            q += sum(x["vc_queries"] for x in st[WARM3:])
        return d, 100.0 * tr / max(q, 1), saved2

    d, pct, saved2 = paired({"viscache.mode": "cv_rr", "pt.vis_secondary": "readwrite"})
    assert pct <= 90.0 and saved2 > 0, (pct, saved2)
    t, crit = image_mean_t(d)
    assert t < crit, (t, crit)
    d, _pct, saved2 = paired({"viscache.mode": "cv_rr", "viscache.q_min": 0.5, "pt.vis_secondary": "readwrite"})
    assert saved2 > 0, saved2
    p, n_px = pixel_chi2_p(d)
    assert p > ALPHA, (p, n_px)
    dc, _, _ = paired({"viscache.mode": "skip", "viscache.vt": 0.5, "pt.vis_secondary": "readwrite"})
    pc, _ = pixel_chi2_p(dc)
    assert pc < ALPHA, pc  # the test has power: a biased cache is caught


def test_skip_saves_shadow_rays_at_secondary_vertices():
    """cornell_3al 16², b = 1, skip readwrite, 12 frames: once warm (frames 6-11) the shadow rays traced at x_2
    (per-bounce table, column 1) are fewer than without the cache in every frame, alive lanes at x_2 are the
    same (the cache never changes the path), and at x_1 too fewer rays are traced in total."""
    kn = {**PT, "pt.bounces": 1}
    a = run_pv(configure("pt", kn, cache=False), "cornell_3al", 12)
    b = run_pv(configure("pt", {**kn, "viscache.mode": "skip", "pt.vis_secondary": "readwrite"}), "cornell_3al", 12)
    for f in range(6, 12):
        pa, pb = a[1][f], b[1][f]
        assert pa[0, 1] == pb[0, 1] > 0, f  # alive at x_2
        assert pb[1, 1] < pa[1, 1], (f, pa[1, 1], pb[1, 1])  # shadow rays at x_2
        assert b[2][f]["vc_queries"] > b[2][f]["vc_traced"], f
    assert sum(b[1][f][1, 0] for f in range(6, 12)) < sum(a[1][f][1, 0] for f in range(6, 12))


def test_traced_viscache_knobs_do_not_recompile_pt():
    """pt 8², b = 1, readwrite: frames with ct, vt, q_min, footprint_px, pt_level_offset and pt.cache_depth
    moved (cv_rr), and pt.bounces moved, leave ``frame._cache_size()`` unchanged."""
    sc, acc = scene("cornell_3al")
    base = configure("pt", {**PT, "pt.bounces": 1, "viscache.mode": "cv_rr", "pt.vis_secondary": "readwrite"},
                     res=8)
    sc = R.prepare(sc, base.cfg)
    st = init_state(base.cfg, sc)
    st, _, _ = R.frame(base.cfg, sc, acc, st, base.params, jnp.uint32(0))
    n0 = R.frame._cache_size()
    vc = base.params.viscache
    for field, val in (("ct", 1.0), ("vt", 0.3), ("q_min", 0.5), ("footprint_px", 2.0), ("pt_level_offset", 2),
                       ("cache_depth", 1)):
        p = base.params.replace(viscache=vc.replace(**{field: jnp.asarray(val, getattr(vc, field).dtype)}))
        R.frame(base.cfg, sc, acc, st, p, jnp.uint32(3))
    R.frame(base.cfg, sc, acc, st, base.params.replace(pt=base.params.pt.replace(bounces=jnp.int32(2))),
            jnp.uint32(4))
    assert R.frame._cache_size() == n0


def test_vis_secondary_off_read_readwrite():
    """cornell_3al 16², b = 1, skip, 8 frames per setting.  off: vc_queries = the queries at x_1 only (equal to
    read's minus x_2's); read: its table after every frame is off's, bitwise (x_2 never writes; x_1's decisions
    read only the table), yet it answers at x_2 (more vc_queries, fewer shadow rays at x_2 than off once warm);
    readwrite: its table differs from off's (x_2 trains it).  pt_level_offset = 2 under read: the table is still
    off's (the offset moves only x_{j >= 2}'s keys) but x_2's decisions change (vc_traced differs)."""
    kn = {**PT, "pt.bounces": 1, "viscache.mode": "skip"}
    out = {vs: run_pv(configure("pt", {**kn, "pt.vis_secondary": vs}), "cornell_3al", 8)
           for vs in ("off", "read", "readwrite")}
    off, rd, rw = out["off"], out["read"], out["readwrite"]
    for f in range(8):
        for k in off[3][f]:
            assert bits_equal(off[3][f][k], rd[3][f][k]), (f, k)
        # x_1's queries are the same in off and read; read adds x_2's (live queries <= alive lanes at x_2)
        assert off[2][f]["vc_queries"] < rd[2][f]["vc_queries"] <= off[2][f]["vc_queries"] + int(rd[1][f][0, 1])
        assert off[1][f][1, 0] == rd[1][f][1, 0], f  # x_1 traces the same rays
    assert sum(rd[1][f][1, 1] for f in range(4, 8)) < sum(off[1][f][1, 1] for f in range(4, 8))
    assert any(not bits_equal(off[3][f]["key"], rw[3][f]["key"]) or not bits_equal(off[3][f]["N"], rw[3][f]["N"])
               for f in range(8))
    lo = run_pv(configure("pt", {**kn, "pt.vis_secondary": "read", "viscache.pt_level_offset": 2}), "cornell_3al", 8)
    for f in range(8):
        for k in off[3][f]:
            assert bits_equal(off[3][f][k], lo[3][f][k]), (f, k)
    assert [s["vc_traced"] for s in lo[2]] != [s["vc_traced"] for s in rd[2]]
    for f in range(8):
        assert np.all(np.isfinite(lo[0][f])) and np.all(np.isfinite(rw[0][f]))


def test_ct_inf_at_secondary_vertices_matches_no_cache_to_rounding():
    """cornell_3al 16², b = 1, readwrite, ct = inf (nothing trusted, every query traced): every counter but the
    vc_* ones equals pt without the cache, and vc_traced = vc_queries.  The radiance agrees to 1e-5 relative
    (not bit for bit at x_2: the cache's extra consumers of the light sample change XLA's fusion of the
    secondary vertex inside the loop, and with it float contraction in the last bit; at x_1 the routine's
    barrier keeps the bits, see test_b0_with_cache_is_vanilla_with_cache)."""
    kn = {**PT, "pt.bounces": 1}
    a = run_pv(configure("pt", kn, cache=False), "cornell_3al", 3)
    b = run_pv(configure("pt", {**kn, "viscache.mode": "skip", "viscache.ct": math.inf,
                                "pt.vis_secondary": "readwrite"}), "cornell_3al", 3)
    for f in range(3):
        np.testing.assert_allclose(b[0][f], a[0][f], rtol=1e-5, atol=1e-6)
        assert np.array_equal(a[1][f], b[1][f]), f
        assert {k: a[2][f][k] for k in PRE_FIELDS} == {k: b[2][f][k] for k in PRE_FIELDS}, f
        assert b[2][f]["vc_traced"] == b[2][f]["vc_queries"] > 0, f


def test_cache_depth():
    """cornell_3al 16², b = 1, skip readwrite, 6 frames.  pt.cache_depth = 1: the table after every frame, every
    counter and the per-bounce table equal pt.vis_secondary = off's (x_2 traces everything and records nothing),
    the radiance to 1e-5 relative (the rounding reason of the ct = inf test).  pt.cache_depth = 2 answers x_2
    as 0 (every vertex) does: bit for bit the same run."""
    kn = {**PT, "pt.bounces": 1, "viscache.mode": "skip"}
    off = run_pv(configure("pt", {**kn, "pt.vis_secondary": "off"}), "cornell_3al", 6)
    d1 = run_pv(configure("pt", {**kn, "pt.cache_depth": 1}), "cornell_3al", 6)
    d0 = run_pv(configure("pt", kn), "cornell_3al", 6)
    d2 = run_pv(configure("pt", {**kn, "pt.cache_depth": 2}), "cornell_3al", 6)
    for f in range(6):
        for k in off[3][f]:
            assert bits_equal(off[3][f][k], d1[3][f][k]), (f, k)
        assert off[2][f] == d1[2][f], f
        assert np.array_equal(off[1][f], d1[1][f]), f
        np.testing.assert_allclose(d1[0][f], off[0][f], rtol=1e-5, atol=1e-6)
        assert bits_equal(d0[0][f], d2[0][f]) and d0[2][f] == d2[2][f], f
        for k in d0[3][f]:
            assert bits_equal(d0[3][f][k], d2[3][f][k]), (f, k)
    assert sum(s["vc_queries"] for s in d0[2]) > sum(s["vc_queries"] for s in d1[2])


def test_ris_vertices_and_determinism():
    """cornell_3al 16², b = 1, pt.di_secondary = ris (K 2), cv_rr readwrite, 6 frames: the RIS winner's shadow
    ray at x_2 is a cache query too (vc_queries above the vis_secondary = off run's), the radiance is finite,
    and a second run is bit for bit the same (radiance, counters, table: nothing depends on lane order or on
    a float scatter)."""
    kn = {**PT, "pt.bounces": 1, "pt.di_secondary": "ris", "pt.n_local_secondary": 2, "viscache.mode": "cv_rr"}
    a = run_pv(configure("pt", kn), "cornell_3al", 6)
    b = run_pv(configure("pt", kn), "cornell_3al", 6)
    off = run_pv(configure("pt", {**kn, "pt.vis_secondary": "off"}), "cornell_3al", 6)
    for f in range(6):
        assert np.all(np.isfinite(a[0][f]))
        assert bits_equal(a[0][f], b[0][f]) and a[2][f] == b[2][f], f
        for k in a[3][f]:
            assert bits_equal(a[3][f][k], b[3][f][k]), (f, k)
        assert a[2][f]["vc_queries"] > off[2][f]["vc_queries"], f
