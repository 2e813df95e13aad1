"""The restir_3d cell pool at secondary vertices (``pt.di_secondary = pool``, pathtracing.md §3.1), the
per-vertex levels of §2 (T8), and ReSTIR DI at x_1 inside a path (``pt.di_primary``).

* T8: at x_1 every rule gives restir_3d's level (integer equality on a G-buffer); the cone and pdf rules never
  lower the level along a path (checked on real paths of cornell_glossy); dithering's mean level is log2(s/base)
  within 0.01 over 10^5 draws; jitter, dither and fallback reads change only which cell a lane reads.
* T9: pt(pool) against pt(vanilla DI) on cornell_3al at b = 2, per pixel and channel.  The pool makes a run's
  frames dependent (a slot is read by later frames), so the test compares the means of independent runs (each
  its own seed, pool and warm-up): Welch's t on R runs per side, Sidak over the comparisons.
* ``pt.di_primary = restir_3d``: b = 0 gives restir_3d's image; the bounce images k >= 1 are those of pt with
  vanilla DI at x_1 (the same continuation and the same later vertices; to float rounding).
* No recompiles over the traced pool and level knobs; determinism; bad configs name their key.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax import knobs as K
from restirjax import render
from restirjax.accel import build_accel
from restirjax.integrators.pt import VERTEX_FIELDS
from restirjax.restir import hashgrid, levels
from restirjax.scene import load_scene

from conftest import ALPHA


def _setup(kv, res, scene="cornell_3al", seed=0):
    c = K.configure("pt", kv, res, res, seed=seed)
    sc = render.prepare(load_scene(scene), c.cfg)
    return c, sc, build_accel(sc)


def test_T8_every_rule_gives_restir3d_level_at_x1():
    """levels.start + levels.level at x_1 equals the expression restir_3d's pool pass uses (bias 0, no dither),
    integer for integer, on cornell_3al's G-buffer at several footprints."""
    from restirjax.integrators.gbuffer import camera_at, primary

    sc = load_scene("cornell_3al")
    cam = camera_at(sc, jnp.uint32(0), 0.0)
    g = primary(sc, build_accel(sc), render.Screen(24, 16), jnp.uint32(0), jnp.uint32(0), cam)
    base = levels.base_size(sc)
    for fpx in (1.0, 4.0, 16.0, 61.0):
        ref = hashgrid.level_of(fpx * hashgrid.pixel_size(cam, g.depth, 16), base)
        got = levels.level(levels.start(cam, g.depth, 16, fpx).s, base, 0.0)
        assert np.array_equal(np.asarray(ref)[np.asarray(g.hit)], np.asarray(got)[np.asarray(g.hit)])


def test_T8_dither_mean_level_is_the_continuous_level():
    """floor(l) + [u < frac(l)]: E[level] = l exactly; 10^5 draws put the mean within 0.01 (the binomial sd of a
    mean of 10^5 Bernoullis is <= 0.0016, so 0.01 is > 6 sd)."""
    n = 100_000
    base = 1e-3
    for ell in (3.0, 5.3, 7.5, 11.9):
        s = jnp.full((n,), base * 2.0**ell)
        u = jax.random.uniform(jax.random.key(int(ell * 10)), (n,))
        lv = np.asarray(levels.level(s, base, 0.0, True, u), np.float64)
        assert abs(lv.mean() - ell) < 0.01, (ell, lv.mean())
        assert set(np.unique(lv)) <= {np.floor(ell), np.floor(ell) + 1}
    # bias shifts the continuous level; clipping keeps [0, 23]
    s = jnp.full((4,), base * 2.0**5)
    assert np.all(np.asarray(levels.level(s, base, 2.0)) == 7)
    assert np.all(np.asarray(levels.level(s, base, -9.0)) == 0) and np.all(np.asarray(levels.level(s, base, 40.0)) == 23)


def test_T8_cone_and_pdf_levels_never_decrease_along_paths():
    """s_{j+1} >= s_j lane by lane for the cone and pdf rules over random chains of hops (distances, pdfs,
    cosines and lobe spreads drawn at random, five hops); camera may shrink and is not checked."""
    c, sc, _accel = _setup({"pt.di_secondary": "pool", "pt.level_rule": "cone"}, 8)
    n = 512
    key = jax.random.key(7)
    u = jax.random.uniform(key, (6, n, 4))
    p = c.params.pt.replace(c_cone=jnp.float32(0.25), c_pdf=jnp.float32(0.1), cone_lambert=jnp.float32(1.0))
    cam = sc.camera
    for rule in ("cone", "pdf"):
        fp = levels.start(cam, 1.0 + 3 * u[0, :, 0], 16, 16.0)
        for j in range(1, 6):
            nxt = levels.advance(rule, fp, p, t=4 * u[j, :, 0], x_next=u[j, :, :3], n_next=jnp.tile(jnp.array([0., 0., 1.]), (n, 1)),
                                 wi=jnp.tile(jnp.array([0., 0.6, 0.8]), (n, 1)), pdf_b=u[j, :, 1] + 1e-3,
                                 spread=u[j, :, 2], eye=cam.origin, cam=cam, height=16, footprint_px=16.0,
                                 base=levels.base_size(sc))
            assert np.all(np.asarray(nxt.s) >= np.asarray(fp.s)), rule
            fp = nxt


RES = 8
RUNS = 6
FRAMES = 48
WARMUP = 8


@functools.lru_cache(maxsize=None)
def _run_means(kind: str, b: int):
    """Per-pixel means of RUNS independent runs (seed r: own pool, WARMUP frames, then FRAMES frames)."""
    kv = {"pt.bounces": b, "pt.rr_start": 2}
    if kind.startswith("pool"):
        kv.update({"pt.di_secondary": "pool", "pt.n_local_secondary": 2, "pt.k_pool_secondary": 8})
    if kind == "pool_all":  # secondary writers at every vertex, jittered dithered lookups with fallback reads
        kv.update({"pt.pool_write_depth": 0, "pt.jitter": 1.0, "pt.level_dither": True, "pt.read_fallback": 2,
                   "pt.write_levels": 2, "pt.key_normal": True, "pt.pool_max_age": 3})
    c, sc, accel = _setup(kv, RES)
    out, tot = [], None
    for r in range(RUNS):
        p = render.make_params(500 + 97 * r + {"vanilla": 0, "pool": 1, "pool_all": 2}[kind], c.cfg, pt=c.params.pt)
        st0 = render.init_state(c.cfg, sc)
        st1, _, _, _ = render.accumulate(c.cfg, sc, accel, st0, p, jnp.uint32(0), WARMUP)
        _, s1, _, t = render.accumulate(c.cfg, sc, accel, st1, p, jnp.uint32(WARMUP), FRAMES)
        out.append(np.asarray(s1, np.float64) / FRAMES)
        t = jax.device_get(t)
        tot = t if tot is None else jax.tree.map(lambda a, b: a + b, tot, t)
    return np.stack(out), tot


@pytest.mark.slow  # ~1 min CPU: three compiles, 3 x 6 x 56 frames at 8 x 8
@pytest.mark.stat(1)  # per case: one Sidak-corrected family
@pytest.mark.parametrize("kind", ["pool", "pool_all"])
def test_T9_pool_at_secondary_vertices_matches_vanilla_di(kind):
    """cornell_3al, 8 x 8, b = 2: per pixel and channel Welch t of the run means, p above the Sidak bound of the
    192 comparisons at ALPHA (t distribution, Welch-Satterthwaite dof).  ``pool``: x_1 writes, x_2 and x_3 read.
    ``pool_all``: every vertex writes (pt.pool_write_depth 0, pyramid writes at 2 coarser levels, normal-keyed
    cells) and reads slots at most 3 frames old with jitter, dither and fallback (T8's
    "leave the mean image unchanged", here against the independent vanilla estimate).  The pool is read: the
    secondary vertices find their cells (pool_hit_pct > 0)."""
    mp, tp_ = _run_means(kind, 2)
    mv, tv = _run_means("vanilla", 2)
    vp, vv = mp.var(0, ddof=1) / RUNS, mv.var(0, ddof=1) / RUNS
    t = (mp.mean(0) - mv.mean(0)) / np.sqrt(vp + vv + 1e-30)
    df = (vp + vv) ** 2 / (vp**2 / (RUNS - 1) + vv**2 / (RUNS - 1) + 1e-30)
    m = t.size
    a = 1.0 - (1.0 - ALPHA) ** (1.0 / m)
    p = 2 * stats.t.sf(np.abs(t), df)
    assert np.min(p) > a, (float(np.max(np.abs(t))), float(np.min(p)), a, float(mp.mean()), float(mv.mean()))
    pv = np.asarray(tp_.pt_vertex)
    hits, alive = pv[VERTEX_FIELDS.index("pool_hits")], pv[VERTEX_FIELDS.index("alive")]
    assert hits[0] == 0 and hits[1] > 0.5 * alive[1], (hits, alive)
    assert np.asarray(tv.pt_vertex)[VERTEX_FIELDS.index("pool_hits")].sum() == 0


def test_secondary_writers_fill_cells_x1_does_not():
    """pt.pool_write_depth 0 (every vertex) writes into cells that x_1's writers alone never claim (a traced knob:
    no recompile), and the inserts go to the next frame's pool only."""
    c, sc, accel = _setup({"pt.di_secondary": "pool", "pt.bounces": 3, "pt.level_bias": 2.0}, 12)
    out = {}
    n0 = None
    for depth in (1, 0):
        p = render.make_params(3, c.cfg, pt={"bounces": 3, "level_bias": 2.0, "pool_write_depth": depth})
        st = render.init_state(c.cfg, sc)
        for i in range(16):
            st, _, _ = render.frame(c.cfg, sc, accel, st, p, jnp.uint32(i))
        n0 = n0 or render.frame._cache_size()
        out[depth] = (int(np.sum(np.asarray(st.keys) != 0)), int(np.sum(np.asarray(st.pool.res.light) >= 0)))
    assert render.frame._cache_size() == n0
    assert out[0][0] > out[1][0] and out[0][1] > out[1][1], out


def test_pool_knobs_are_traced_and_the_pool_fills():
    """One compile over every traced pool / level knob (k_pool_secondary, n_local_secondary, level_bias, jitter,
    read_fallback, c_cone, cone_lambert); each reaches the image; the fill writes the pool; determinism."""
    kv = {"pt.di_secondary": "pool", "pt.level_rule": "cone", "pt.bounces": 2}
    c, sc, accel = _setup(kv, 12)
    cfg = c.cfg
    assert [n for n, _ in render.passes(cfg)] == ["gbuffer", "pool_fill", "pt"]
    st = render.init_state(cfg, sc)
    p0 = render.make_params(1, cfg, pt={"bounces": 2})
    for i in range(4):
        st, _, _ = render.frame(cfg, sc, accel, st, p0, jnp.uint32(i))
    assert int(np.sum(np.asarray(st.pool.res.light) >= 0)) > 0 and int(np.sum(np.asarray(st.keys) != 0)) > 0
    n0 = render.frame._cache_size()
    base = np.asarray(render.frame(cfg, sc, accel, st, p0, jnp.uint32(4))[1])
    again = np.asarray(render.frame(cfg, sc, accel, st, p0, jnp.uint32(4))[1])
    assert np.array_equal(base, again)  # T13
    for kw in ({"k_pool_secondary": 0}, {"k_pool_secondary": 16}, {"n_local_secondary": 1}, {"level_bias": 2.0},
               {"jitter": 1.0}, {"c_cone": 4.0}):
        p = render.make_params(1, cfg, pt={"bounces": 2, **kw})
        img = np.asarray(render.frame(cfg, sc, accel, st, p, jnp.uint32(4))[1])
        assert not np.array_equal(img, base), kw
        assert np.all(np.isfinite(img))
    # knobs that act only on top of another setting (at 12 x 12 the pixel footprint dominates small cones): the
    # Lambert spread once cones matter, and fallback reads from cells 3 levels finer than the written ones
    for ctx, kw in (({"c_cone": 4.0}, {"cone_lambert": 0.1}), ({"level_bias": -3.0}, {"read_fallback": 3})):
        imgs = [np.asarray(render.frame(cfg, sc, accel, st, render.make_params(1, cfg, pt={"bounces": 2, **ctx, **k}),
                                        jnp.uint32(4))[1]) for k in ({}, kw)]
        assert not np.array_equal(*imgs), kw
    assert render.frame._cache_size() == n0


def test_pyramid_writes_and_normal_keys_fill_more_cells():
    """pt.write_levels 0 / 1 / 2 (traced: one compile) claim strictly more buckets, every added one at a coarser
    level of a writer's cell; pt.key_normal (static) keys cells by the normal octant: a cube whose writers face
    different octants owns more buckets, and the renders stay finite and deterministic."""
    c, sc, accel = _setup({"pt.di_secondary": "pool", "pt.bounces": 1}, 12)
    occupied, n0 = [], None
    for wl in (0, 1, 2):
        p = render.make_params(3, c.cfg, pt={"bounces": 1, "write_levels": wl})
        st = render.init_state(c.cfg, sc)
        for i in range(16):
            st, _, _ = render.frame(c.cfg, sc, accel, st, p, jnp.uint32(i))
        n0 = n0 or render.frame._cache_size()
        occupied.append(int(np.sum(np.asarray(st.keys) != 0)))
    assert render.frame._cache_size() == n0
    assert occupied[0] < occupied[1] < occupied[2], occupied
    cn, scn, accn = _setup({"pt.di_secondary": "pool", "pt.bounces": 1, "pt.key_normal": True}, 12)
    p = render.make_params(3, cn.cfg, pt={"bounces": 1, "write_levels": 0})
    st = render.init_state(cn.cfg, scn)
    for i in range(16):
        st, L, _ = render.frame(cn.cfg, scn, accn, st, p, jnp.uint32(i))
    assert int(np.sum(np.asarray(st.keys) != 0)) > occupied[0]
    assert np.all(np.isfinite(np.asarray(L)))


def test_pool_max_age_expires_slots_by_their_write_frame():
    """pt.pool_max_age (traced): slots carry their write frame (``Pool.born``); a read at frame f takes a drawn slot
    only if f - born <= max_age (0: any age).  In a render, ageing changes the image without a recompile, and
    max_age >= the frame count reads exactly what max_age 0 reads."""
    from restirjax.restir import pool as pool_mod
    from restirjax.restir import reservoir as rs

    c, sc, accel = _setup({"pt.di_secondary": "pool", "pt.bounces": 1}, 8)
    p0 = render.make_params(5, c.cfg, pt={"bounces": 1})
    st = render.init_state(c.cfg, sc)
    for i in range(10):
        st, _, _ = render.frame(c.cfg, sc, accel, st, p0, jnp.uint32(i))
    born = np.asarray(st.pool.born)
    written = np.asarray(st.pool.res.light) >= 0
    assert np.all(born[written] >= 0) and np.all(born <= 9) and np.all(born >= -1)  # (a writer may store an empty
    assert 0 < np.sum(born >= 0) < born.size  # reservoir: born, light -1); untouched slots stay -1
    n0 = render.frame._cache_size()
    imgs = {a: np.asarray(render.frame(c.cfg, sc, accel, st, render.make_params(5, c.cfg, pt={"bounces": 1,
                                                                                             "pool_max_age": a}),
                                       jnp.uint32(10))[1]) for a in (0, 1, 10)}
    assert render.frame._cache_size() == n0
    assert np.array_equal(imgs[0], imgs[10]) and not np.array_equal(imgs[0], imgs[1])
    # pool.read directly: one cell of 4 slots written at frames 0, 5, 8, 9; at frame 10 with max_age 2 only the
    # last two may be drawn
    P = pool_mod.empty_pool(1, 4)
    r = rs.empty(4).replace(light=jnp.zeros(4, jnp.int32), W=jnp.ones(4), M=jnp.ones(4))
    P = P.replace(res=r, born=jnp.array([0, 5, 8, 9], jnp.int32))
    from restirjax.restir.bridge import empty_surface
    s = empty_surface(64).replace(hit=jnp.ones(64, bool))
    _st, q, ok, _src = pool_mod.read(sc, P, 4, jnp.zeros(64, jnp.int32), 16, 16, rs.empty(64), s, jax.random.key(0),
                                     max_age=jnp.int32(2), frame=jnp.uint32(10))
    q, ok = np.asarray(q), np.asarray(ok)
    assert set(q[ok].tolist()) == {2, 3} and set(q[~ok].tolist()) <= {0, 1} and ok.any() and (~ok).any()


def test_normal_tag_separates_octants_only():
    """hashgrid.normal_tag: 8 distinct non-zero tags, one per octant; a tagged key differs from the untagged one
    and from the opposite octant's in the same cube, and tag None is the plain key."""
    n = jnp.array([[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)]) * 0.577
    tags = np.asarray(hashgrid.normal_tag(n))
    assert sorted(tags.tolist()) == list(range(1, 9))
    c = jnp.zeros((8, 3), jnp.int32) + jnp.array([3, -5, 7], jnp.int32)
    lv = jnp.full((8,), 4, jnp.int32)
    plain = np.asarray(hashgrid.hash_key(c, lv)[1])
    tagged = np.asarray(hashgrid.hash_key(c, lv, hashgrid.normal_tag(n))[1])
    assert len(set(plain.tolist())) == 1 and len(set(tagged.tolist())) == 8 and plain[0] not in set(tagged.tolist())
    assert np.array_equal(np.asarray(hashgrid.hash_key(c, lv, None)[0]), np.asarray(hashgrid.hash_key(c, lv)[0]))


@pytest.mark.parametrize("kv,key", [
    ({"pt.di_secondary": "pool", "pt.write_levels": 3}, "pt.write_levels"),  # above pt.max_write_levels = 2
    ({"pt.key_normal": True}, "pt.key_normal"),  # inert without the pool

    ({"pt.di_secondary": "pool", "pt.di_primary": "rtxdi_falcor"}, "pt.di_primary"),
    ({"pt.di_secondary": "pool", "pt.k_pool_secondary": 17}, "pt.k_pool_secondary"),
    ({"pt.di_secondary": "pool", "pt.level_rule": "sphere"}, "pt.level_rule"),
    ({"pt.di_secondary": "pool", "pt.read_fallback": 4}, "pt.read_fallback"),
    ({"pt.level_rule": "cone"}, "pt.level_rule"),  # inert without the pool: refused, not ignored
    ({"pool.k_pool": 4}, "pool.k_pool"),  # a ReSTIR knob with no ReSTIR part
    ({"pt.di_secondary": "pool", "pool.k_pool": 4}, "pool.k_pool"),  # the fill does not read the pool at x_1
    ({"pt.di_secondary": "pool", "pt.c_pdf": 0.3}, "pt.c_pdf"),  # rule camera
])
def test_bad_pool_config_names_the_key(kv, key):
    with pytest.raises(K.KnobError) as e:
        K.configure("pt", kv, 8, 8)
    assert e.value.key == key, str(e.value)


def test_pool_effective_values_record_what_rendered():
    e = K.configure("pt", {"pt.di_secondary": "pool", "pt.level_rule": "pdf", "pool.footprint_px": 8.0}, 8, 8).effective
    assert (e["pt.di_secondary"], e["pt.level_rule"], e["pt.c_pdf"], e["pool.footprint_px"]) == ("pool", "pdf", 0.1, 8.0)
    assert "pt.c_cone" not in e and "pool.k_pool" not in e and "restir.spatial.radius" not in e
    e = K.configure("pt", {"pt.di_primary": "restir_3d", "restir.spatial.radius": 12.0}, 8, 8).effective
    assert e["pt.di_primary"] == "restir_3d" and e["restir.spatial.radius"] == 12.0 and e["pool.k_pool"] == 16
    assert "pt.level_rule" not in e


@pytest.mark.slow  # ~40 s CPU: restir_3d and pt compiles
def test_di_primary_restir3d_b0_is_restir3d_and_its_bounces_are_pts():
    """b = 0: the image of restir_3d (the same passes, then no continuation ray).  b = 2: the bounce images
    k = 1, 2 (only_bounce) equal pt's with vanilla DI at x_1 to float rounding (1e-5 relative: the continuation
    from x_1 uses vanilla's BSDF stream in both; x_1's DI is the only difference)."""
    res = 10
    c3 = K.configure("restir_3d", {}, res, res, seed=2)
    cp = K.configure("pt", {"pt.di_primary": "restir_3d", "pt.bounces": 0}, res, res, seed=2)
    sc = render.prepare(load_scene("cornell_3al"), cp.cfg)
    accel = build_accel(sc)
    assert cp.cfg.restir == c3.cfg.restir
    s3, sp = render.init_state(c3.cfg, sc), render.init_state(cp.cfg, sc)
    for i in range(3):
        s3, L3, _ = render.frame(c3.cfg, sc, accel, s3, c3.params, jnp.uint32(i))
        sp, Lp, st = render.frame(cp.cfg, sc, accel, sp, cp.params, jnp.uint32(i))
        np.testing.assert_allclose(np.asarray(Lp), np.asarray(L3), rtol=1e-6, atol=1e-7)
    assert int(st.rays) > res * res
    cv = K.configure("pt", {"pt.bounces": 2}, res, res, seed=2)
    for k in (1, 2):
        pr = render.make_params(2, cp.cfg, pt={"bounces": 2, "only_bounce": k})
        pv = render.make_params(2, cv.cfg, pt={"bounces": 2, "only_bounce": k})
        a = np.asarray(render.frame(cp.cfg, sc, accel, render.init_state(cp.cfg, sc), pr, jnp.uint32(4))[1])
        b = np.asarray(render.frame(cv.cfg, sc, accel, render.init_state(cv.cfg, sc), pv, jnp.uint32(4))[1])
        assert a.max() > 0
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
