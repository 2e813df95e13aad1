"""bdpt's light-vertex cache (``bdpt.lvc``, step 50): the T1 furnace, T12 against pt per pixel, the share = 0
identity, T13 determinism, T4 and the knobs.

Statistical tests state their false-alarm rate as in tests/test_bdpt.py: two-sided z-tests, Sidak-corrected per
test function to ``ALPHA`` = 0.01; bdpt and pt share no random numbers (different seeds; the cache draws a stream pt
never draws).
"""
from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import knobs as K
from restirjax import render
from restirjax.accel import build_accel
from restirjax.integrators import bdpt as BD
from restirjax.integrators.pt import PTStatic
from restirjax.scene import load_scene

from test_bdpt import MAXB, RES, T12_FRAMES, _check_t12, _moments, _pixel_z, pixel_moments
from test_pt import _z_crit, frame_means, furnace, truth, with_albedo

FP = 2.0  # bdpt.lvc_footprint in the small test images: cells of 2 px, so an 8 x 8 (16 x 16) image has several keys


@functools.lru_cache(maxsize=None)
def _setup(scene: str, lvc: str, res: int = RES, max_bounces: int = MAXB):
    cfg = render.RenderConfig(variant="bdpt", width=res, height=res, pt=PTStatic(max_bounces),
                              bdpt=BD.BDPTStatic(lvc=lvc))
    sc = render.prepare(furnace(name="bdpt_lvc_furnace") if scene == "furnace" else load_scene(scene), cfg)
    return cfg, sc, build_accel(sc)


# ---------------------------------------------------------------------------------------------------
# T1: the closed-cube furnace (the image mean tests the cache's n / N normalisation over the whole screen)

FURNACE_GRID = [("scene", 0.9, 3, 0.5, 4, 1.0), ("scene", 0.5, 1, 1.0, 1, 1.0), ("scene", 1.0, 3, 1.0, 8, 1.0),
                ("cell", 0.9, 3, 0.5, 4, 1.0), ("cell", 1.0, 1, 1.0, 8, 1.0), ("cell", 0.5, 3, 1.0, 2, 1.0),
                ("scene", 0.9, 3, 1.0, 4, 0.25)]  # scope, rho, b, share, k, bdpt.light_paths (the cache's n / M)


@pytest.mark.stat(1)
def test_T1_furnace_with_the_cache():
    """Both scopes (rho, b, bdpt.lvc_share, bdpt.k_lvc, bdpt.light_paths in ``FURNACE_GRID``; share 1: every
    connection that the cache can produce comes from the cache alone; light_paths 0.25: the cache of M = N / 4 light
    paths): the image mean of 256 frames (16 x 16) against L_e (1 - rho^{b+2}) / (1 - rho), Sidak over the 7 cases at
    ALPHA (|z| < 3.19).  The cache connections trace shadow rays: more than the same frames without the cache."""
    res = []
    for i, (scope, rho, b, share, k, f) in enumerate(FURNACE_GRID):
        cfg, sc, accel = _setup("furnace", scope, 16, 4)
        p = render.make_params(5000 + i, cfg, pt={"bounces": b},
                               bdpt={"lvc_share": share, "k_lvc": k, "light_paths": f,
                                     **({"lvc_footprint": FP} if scope == "cell" else {})})
        (m, _lo, _hi, nf), tot = frame_means(cfg, with_albedo(sc, rho), accel, p, jnp.uint32(0))
        assert int(np.sum(nf)) == 0 and 0 < int(tot.shadow_rays) <= int(tot.vis_queries)
        cfg0, sc0, accel0 = _setup("furnace", "off", 16, 4)
        _m0, tot0 = frame_means(cfg0, with_albedo(sc0, rho), accel0,
                                render.make_params(5000 + i, cfg0, pt={"bounces": b}, bdpt={"light_paths": f}),
                                jnp.uint32(0))
        assert int(tot.shadow_rays) > int(tot0.shadow_rays)
        m = np.asarray(m, np.float64)
        t = truth(rho, b)
        res.append(((scope, rho, b, share, k, f), (m.mean() - t) / (m.std(ddof=1) / np.sqrt(len(m)))))
    zc = _z_crit(len(res))
    print("bdpt cache furnace", [(c, round(z, 2)) for c, z in res], f"crit {zc:.2f}")
    assert all(abs(z) < zc for _, z in res), res


# ---------------------------------------------------------------------------------------------------
# T12: bdpt with the cache = pt in expectation, per pixel


@functools.lru_cache(maxsize=None)
def _lvc_moments(scene: str, scope: str, b: int, frames: int, seed: int, share: float, k: int):
    cfg, sc, accel = _setup(scene, scope)
    kw = {"lvc_share": share, "k_lvc": k, **({"lvc_footprint": FP} if scope == "cell" else {})}
    return pixel_moments(cfg, sc, accel, render.make_params(seed, cfg, pt={"bounces": b}, bdpt=kw), frames)[0]


T12_CASES = [("scene", 1, 1.0, 4), ("scene", 3, 0.5, 4), ("cell", 3, 1.0, 8)]  # scope, b, share, k


@pytest.mark.stat(1)
def test_T12_bdpt_with_the_cache_equals_pt_per_pixel():
    """cornell_1al, each case of ``T12_CASES`` against pt at its b (pt's seeds as tests/test_bdpt.py's T12, bdpt's
    900 + case): 3 x 64 pixels x 3 channels, Sidak over the 576 comparisons at ALPHA (|z| < 4.30)."""
    res = []
    for c, (scope, b, share, k) in enumerate(T12_CASES):
        z = _pixel_z(_lvc_moments("cornell_1al", scope, b, T12_FRAMES, 900 + c, share, k),
                     _moments("pt", "cornell_1al", b, T12_FRAMES, 202 + b), T12_FRAMES)
        res.append(((scope, b, share, k), float(np.max(np.abs(z))), z))
    _check_t12(res, len(T12_CASES) * RES * RES * 3)


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("scene", ["cornell_glossy", "cornell_1pl"])
def test_T12_bdpt_with_the_cache_equals_pt_per_pixel_slow(scene):
    """The GGX box and the point light (a delta y_0 in the cache entries' light paths) at b = 3, both scopes at share
    1: 2 x 64 x 3 comparisons, Sidak at ALPHA (|z| < 4.15); 8192 frames (the point light's tails, test_bdpt.py)."""
    frames = 8192
    res = []
    for c, scope in enumerate(("scene", "cell")):
        z = _pixel_z(_lvc_moments(scene, scope, 3, frames, 950 + c, 1.0, 4),
                     _moments("pt", scene, 3, frames, 202 + 3), frames)
        res.append((scope, float(np.max(np.abs(z))), z))
    _check_t12(res, 2 * RES * RES * 3)


def test_share_zero_is_bdpt_without_the_cache():
    """bdpt.lvc_share = 0: the cache connections carry weight 0 and the own connections their full weight, so the
    image is bdpt's without the cache (same seed and frame; within 1e-6 of the peak: XLA may fuse the extra
    multiply-by-one differently), while the cache's shadow rays are still traced and counted."""
    cfg0, sc0, accel0 = _setup("cornell_3al", "off")
    _s, L0, s0 = render.frame(cfg0, sc0, accel0, render.init_state(cfg0, sc0),
                              render.make_params(3, cfg0, pt={"bounces": 3}), jnp.uint32(2))
    for scope in ("scene", "cell"):
        cfg, sc, accel = _setup("cornell_3al", scope)
        _s, L, s = render.frame(cfg, sc, accel, render.init_state(cfg, sc),
                                render.make_params(3, cfg, pt={"bounces": 3}, bdpt={"lvc_share": 0.0}), jnp.uint32(2))
        L0n, Ln = np.asarray(L0, np.float64), np.asarray(L, np.float64)
        np.testing.assert_allclose(Ln, L0n, rtol=0, atol=1e-6 * L0n.max())
        assert int(s.shadow_rays) > int(s0.shadow_rays) and int(s.vis_queries) > int(s0.vis_queries)
        assert int(s.rays) - int(s.shadow_rays) == int(s0.rays) - int(s0.shadow_rays)  # camera + BSDF rays


# ---------------------------------------------------------------------------------------------------
# The cache's structure, determinism, recompiles, knobs


def test_cache_runs_hold_every_live_light_vertex_under_its_key():
    """``lvc_build``: the sorted keys are sorted, every live light vertex y_1 ... y_b is an entry once (rows > b
    and dead vertices are not), and each entry's key is ``lvc_key`` of its position; the scene scope has one key."""
    cfg, sc, accel = _setup("cornell_3al", "cell")
    from restirjax.integrators.gbuffer import camera_at

    cam = camera_at(sc, jnp.uint32(0), 0.0)
    lrec, _dl, _r = BD.light_subpaths(sc, accel, RES * RES, jnp.int32(2), MAXB, jnp.uint32(1), jnp.uint32(0))
    for scope in ("cell", "scene"):
        keys, skeys, order = BD.lvc_build(sc, lrec, jnp.int32(2), MAXB, cam, RES, jnp.float32(FP), scope)
        keys, skeys, order = np.asarray(keys), np.asarray(skeys), np.asarray(order)
        assert np.all(np.diff(skeys.astype(np.int64)) >= 0)
        assert sorted(order.tolist()) == list(range(MAXB * RES * RES))
        alive = np.asarray(lrec["alive"][1:MAXB + 1]) & (np.arange(1, MAXB + 1)[:, None] <= 2)
        assert np.array_equal(keys != BD._NO_KEY, alive) and alive[0].any() and not alive[2].any()
        want = np.asarray(BD.lvc_key(sc, lrec["x"][1], cam, RES, jnp.float32(FP), scope))
        assert np.array_equal(keys[0][alive[0]], want[alive[0]])
        live_keys = np.unique(keys[alive])
        assert (len(live_keys) == 1) == (scope == "scene")


def test_T13_same_seed_same_bits_with_the_cache():
    cfg, sc, accel = _setup("cornell_1al", "cell")
    st = render.init_state(cfg, sc)
    p = render.make_params(5, cfg, pt={"bounces": 3}, bdpt={"k_lvc": 8, "lvc_footprint": FP})
    a = render.frame(cfg, sc, accel, st, p, jnp.uint32(9))
    b = render.frame(cfg, sc, accel, st, p, jnp.uint32(9))
    assert np.array_equal(np.asarray(a[1]), np.asarray(b[1]))
    assert jax.tree.all(jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), a[2], b[2]))


def test_T4_cache_knobs_never_recompile():
    """bdpt.k_lvc (1 ... 16), bdpt.lvc_share and bdpt.lvc_footprint are traced: one compiled frame."""
    cfg, sc, accel = _setup("cornell_1al", "cell")
    st = render.init_state(cfg, sc)
    render.frame(cfg, sc, accel, st, render.make_params(0, cfg, pt={"bounces": 1}), jnp.uint32(0))
    n0 = render.frame._cache_size()
    for i, (k, share, fp) in enumerate(itertools.product((1, 16), (0.0, 1.0), (0.5, 64.0))):
        render.frame(cfg, sc, accel, st, render.make_params(i, cfg, pt={"bounces": 2},
                                                            bdpt={"k_lvc": k, "lvc_share": share, "lvc_footprint": fp}),
                     jnp.uint32(i))
    assert render.frame._cache_size() == n0


def test_cache_knobs_are_recorded_only_when_used():
    """bdpt.lvc is recorded on every bdpt row; k_lvc / lvc_share only with the cache on, lvc_footprint only with
    the cell scope; given with the cache off they are refused, naming the switch."""
    off = K.configure("bdpt", {}, 8, 8).effective
    assert off["bdpt.lvc"] == "off" and not {"bdpt.k_lvc", "bdpt.lvc_share", "bdpt.lvc_footprint"} & set(off)
    sc = K.configure("bdpt", {"bdpt.lvc": "scene", "bdpt.k_lvc": 8}, 8, 8).effective
    assert sc["bdpt.k_lvc"] == 8 and sc["bdpt.lvc_share"] == 0.5 and "bdpt.lvc_footprint" not in sc
    cell = K.configure("bdpt", {"bdpt.lvc": "cell", "bdpt.lvc_footprint": 4.0}, 8, 8)
    assert cell.effective["bdpt.lvc_footprint"] == 4.0 and cell.cfg.bdpt.lvc == "cell"
    with pytest.raises(K.KnobError, match="bdpt.lvc=cell"):
        K.configure("bdpt", {"bdpt.k_lvc": 2}, 8, 8)
    with pytest.raises(K.KnobError, match="bdpt.lvc=cell"):
        K.configure("bdpt", {"bdpt.lvc": "scene", "bdpt.lvc_footprint": 2.0}, 8, 8)


@pytest.mark.parametrize("kv,key", [
    ({"bdpt.lvc": "on"}, "bdpt.lvc"), ({"bdpt.lvc": True}, "bdpt.lvc"),
    ({"bdpt.lvc": "scene", "bdpt.k_lvc": 0}, "bdpt.k_lvc"), ({"bdpt.lvc": "scene", "bdpt.k_lvc": 17}, "bdpt.k_lvc"),
    ({"bdpt.lvc": "scene", "bdpt.lvc_share": 1.5}, "bdpt.lvc_share"),
    ({"bdpt.lvc": "cell", "bdpt.lvc_footprint": 0.0}, "bdpt.lvc_footprint"),
])
def test_bad_cache_config_names_the_key(kv, key):
    with pytest.raises(K.KnobError) as ei:
        K.configure("bdpt", kv, 8, 8)
    assert ei.value.key == key, str(ei.value)
    with pytest.raises(BD.BDPTConfigError, match="bdpt.lvc"):
        BD.BDPTStatic(lvc="global")


# ---------------------------------------------------------------------------------------------------
# The visibility cache on the connections (features: [viscache], stage nee: the cell-pair key)

# trusts keys early and often: one observation, any mean, light buckets ~ the distance (light_angle 1 rad): the
# connections' far ends are spread over the box, so the default 0.0625 rad buckets rarely repeat at 8 x 8
CV_AGGRESSIVE = {"viscache.mode": "cv_rr", "viscache.ct": 1.0, "viscache.vt": 0.5, "viscache.light_angle": 1.0}


def _vc_config(knobs: dict, res: int = RES, b: int = 3, lvc: str = "off"):
    kv = {"pt.bounces": b, "pt.max_bounces": MAXB, "bdpt.lvc": lvc, **knobs}
    if lvc == "cell":
        kv["bdpt.lvc_footprint"] = FP
    return K.configure("bdpt", kv, res, res, 0, features=("viscache",) if knobs else ())


@functools.lru_cache(maxsize=None)
def _vc_moments(scene: str, knobs: tuple, frames: int, seed: int, lvc: str = "off"):
    c = _vc_config(dict(knobs), lvc=lvc)
    sc = render.prepare(load_scene(scene), c.cfg)
    accel = build_accel(sc)
    return pixel_moments(c.cfg, sc, accel, c.params.replace(seed=jnp.uint32(seed)), frames)


@pytest.mark.stat(1)
def test_T12_cv_rr_on_connections_equals_pt_per_pixel():
    """bdpt with the visibility cache in cv_rr mode answering every connection (and, second case, the cell-scope
    cache connections too), trusting keys after one observation (``CV_AGGRESSIVE``: about 40 % of the connections are
    answered from the cache), against pt at b = 3 on cornell_1al: 2 x 64 x 3 comparisons, Sidak at ALPHA (|z| < 4.15).  The
    cache must have skipped shadow rays (vc_traced < vc_queries), else the test tests nothing."""
    ref = _moments("pt", "cornell_1al", 3, T12_FRAMES, 202 + 3)
    res = []
    for c, lvc in enumerate(("off", "cell")):
        mv, tot = _vc_moments("cornell_1al", tuple(CV_AGGRESSIVE.items()), T12_FRAMES, 960 + c, lvc)
        assert int(tot.vc_traced) < 0.8 * int(tot.vc_queries), (int(tot.vc_traced), int(tot.vc_queries))
        z = _pixel_z(mv, ref, T12_FRAMES)
        res.append((lvc, float(np.max(np.abs(z))), z))
    _check_t12(res, 2 * RES * RES * 3)


def test_cache_that_trusts_nothing_is_no_cache():
    """viscache.ct = inf: no key is ever trusted, so every connection is traced and the image is bdpt's without the
    cache (same seed, 16 frames; within 1e-6 of the peak: the cache's build fuses the arithmetic differently) with
    the same shadow rays; every connection is a cache query and is traced."""
    (m0, _v0), t0 = _vc_moments("cornell_3al", (), 16, 7)
    (m1, _v1), t1 = _vc_moments("cornell_3al", (("viscache.mode", "cv_rr"), ("viscache.ct", float("inf"))), 16, 7)
    np.testing.assert_allclose(m1, m0, rtol=0, atol=1e-6 * m0.max())
    assert int(t1.shadow_rays) == int(t0.shadow_rays)
    assert int(t1.vc_traced) == int(t1.vc_queries) > 0


def test_cache_on_connections_learns_and_records():
    """With the cache the table fills (live keys after the frames) and the skip mode (biased: its rows say
    viscache.mode=skip) runs finite; configure records the viscache knobs on the bdpt row."""
    _mv, tot = _vc_moments("cornell_3al", (("viscache.mode", "skip"),), 16, 8)
    assert int(tot.vc_live_keys) > 0 and int(tot.vc_traced) <= int(tot.vc_queries)
    eff = _vc_config(CV_AGGRESSIVE).effective
    assert eff["viscache.mode"] == "cv_rr" and eff["viscache.ct"] == 1.0 and eff["bdpt.lvc"] == "off"
    with pytest.raises(K.KnobError, match="viscache"):
        K.configure("bdpt", {"viscache.mode": "cv_rr"}, 8, 8)  # without features: [viscache]
