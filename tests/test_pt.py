"""The path tracer ``pt`` (pathtracing.md §7): T1 closed-cube furnace against its analytic answer, T2 black
albedo exact, T3 b = 0 = vanilla bit for bit, T4 no recompiles over the traced pt knobs (and b's image
independent of the static capacity), T5 counters in the furnace (the scalars and the per-bounce table), T13 determinism; the pt knobs and the
per-b reference key.

Statistical tests: T1 only.  Each furnace case Z-tests the image mean of F frames (F independent per-frame
means: every pixel and frame has its own random numbers) against L_e (1 - rho^{b+2}) / (1 - rho); a test
function's cases are Sidak-corrected to the family-wise false-alarm rate ``ALPHA`` (tests/conftest.py),
fixed seeds (one per case, so cases do not share random numbers).

The furnace: a closed cube [-1, 1]^3 of 12 inward-facing one-sided emissive triangles, L_e = 1, Lambertian
albedo rho, the camera inside.  Irradiance inside a closed uniform enclosure is pi L, so bounce k adds
rho^k L_e; with NEE at x_1 ... x_{b+1} the pixel's expectation is sum_{k=0}^{b+1} rho^k.  rho is changed by
replacing the scene's albedo array (the scene's content hash, part of the compiled program's key, is kept),
so the whole grid runs on one compiled frame per sampler.
"""
from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax import knobs as K
from restirjax import reference as R
from restirjax import render
from restirjax.accel import build_accel
from restirjax.integrators.pt import VERTEX_FIELDS, PTStatic
from restirjax.pipeline import FrameState
from restirjax.scene import load_scene
from restirjax.scene.scene import CameraSpec, Environment, Material, make_scene

from conftest import ALPHA

RES = 16
N_PX = RES * RES


def furnace(rho: float = 0.5, name: str = "pt_furnace"):
    corners = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    faces = []
    for q in quads:
        for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
            p = corners[list(t)]
            inward = np.dot(np.cross(p[1] - p[0], p[2] - p[0]), -p.mean(0)) > 0
            faces.append(t if inward else (t[0], t[2], t[1]))
    return make_scene(corners, np.array(faces), np.zeros(12, int),
                      [Material(albedo=(rho,) * 3, emission=(1.0, 1.0, 1.0))],
                      CameraSpec(origin=(0.1, -0.2, 0.05), target=(0.3, 0.2, 1.0), vfov_deg=90.0), name=name)


def with_albedo(scene, rho):
    return scene.replace(mat_albedo=jnp.full_like(scene.mat_albedo, rho))


def truth(rho, b):
    return float(b + 2) if rho == 1.0 else (1.0 - rho ** (b + 2)) / (1.0 - rho)


FRAMES = 256


@functools.partial(jax.jit, static_argnums=(0,))
def frame_means(cfg, scene, accel, params, frame0):
    """Per ``FRAMES`` frames: image means (channel 0), minima and maxima over pixels and channels, non-finite
    counts; and the counters summed over the frames."""
    def body(tot, i):
        _, L, s = render._frame(cfg, scene, accel, FrameState(), params, frame0 + i)
        return jax.tree.map(lambda a, b: a + b, tot, s), (jnp.mean(L[..., 0]), jnp.min(L), jnp.max(L), s.nonfinite)
    tot, out = jax.lax.scan(body, render.FrameStats.zeros(cfg), jnp.arange(FRAMES, dtype=jnp.uint32))
    return out, tot


@functools.lru_cache(maxsize=None)
def _furnace_setup(sampler: str, max_bounces: int = 8):
    cfg = render.RenderConfig(variant="pt", sampler=sampler, width=RES, height=RES, pt=PTStatic(max_bounces))
    sc = render.prepare(furnace(), cfg)
    return cfg, sc, build_accel(sc)


def _z_crit(m: int) -> float:
    """Two-sided Sidak critical |z| of m comparisons at family-wise rate ALPHA."""
    return float(stats.norm.isf((1.0 - (1.0 - ALPHA) ** (1.0 / m)) / 2.0))


def _furnace_grid(cases):
    """[(case, mean, truth, z)] of the furnace cases (sampler, rho, b, rr, rr_pmax); checks T5's counters
    on the way (RR off: every lane lives through x_{b+1} in the closed cube)."""
    out = []
    for i, (sampler, rho, b, rr, pmax) in enumerate(cases):
        cfg, sc, accel = _furnace_setup(sampler)
        p = render.make_params(1000 + i, cfg, pt={"bounces": b, "rr": rr, "rr_start": 2, "rr_pmax": pmax})
        (m, _lo, _hi, nf), tot = frame_means(cfg, with_albedo(sc, rho), accel, p, jnp.uint32(0))
        assert int(np.sum(nf)) == 0
        _check_counters(tot, b, exact=not rr)
        m = np.asarray(m, np.float64)
        t = truth(rho, b)
        z = (m.mean() - t) / (m.std(ddof=1) / np.sqrt(len(m)))
        out.append(((sampler, rho, b, rr, pmax), m.mean(), t, z))
    return out


def _check_counters(tot, b, exact):
    """T5: rays = N + shadow + bsdf summed over the vertices; vis_queries = live vertices; with every lane
    alive through x_{b+1} (``exact``), vis_queries = bsdf rays = N (b + 1) per frame.  The per-bounce table
    (pt.VERTEX_FIELDS, column k = x_{k+1}) sums to the scalars; lanes alive never increase with k and are 0
    past b; RR off: alive = N at every k <= b, and no roulette kills."""
    n = FRAMES * N_PX
    bsdf = int(tot.rays) - n - int(tot.shadow_rays)
    assert 0 < int(tot.shadow_rays) <= int(tot.vis_queries)
    if exact:
        assert int(tot.vis_queries) == n * (b + 1) and bsdf == n * (b + 1), (b, int(tot.vis_queries), bsdf)
    else:
        assert n <= int(tot.vis_queries) <= n * (b + 1) and n <= bsdf <= n * (b + 1), b
    pv = dict(zip(VERTEX_FIELDS, np.asarray(tot.pt_vertex, np.int64)))
    assert pv["alive"].sum() == int(tot.vis_queries) and pv["shadow_rays"].sum() == int(tot.shadow_rays)
    assert pv["bsdf_rays"].sum() == bsdf and np.all(np.diff(pv["alive"]) <= 0) and not np.any(pv["alive"][b + 1:])
    assert pv["alive"][0] == n
    if exact:
        assert np.all(pv["alive"][:b + 1] == n) and not np.any(pv["rr_kills"]), b


def _check_grid(res):
    zc = _z_crit(len(res))
    bad = [(c, f"mean {mu:.5f} truth {t:.5f} z {z:.2f}") for c, mu, t, z in res if not abs(z) < zc]
    worst = max(abs(z) for *_, z in res)
    assert not bad, (f"|z| >= {zc:.2f}", bad)
    return worst


FAST_GRID = [("power", rho, b, rr, 0.95) for rho, b, rr in itertools.product((0.5, 0.9, 1.0), (0, 1, 4), (False, True))]
FULL_GRID = [(s, rho, b, rr, pmax) for s, rho, b, (rr, pmax) in itertools.product(
    ("uniform", "power", "light_bvh"), (0.5, 0.9, 1.0), (0, 1, 4, 8), ((False, 1.0), (True, 0.95), (True, 1.0)))]


@pytest.mark.stat(1)
def test_T1_T2_T5_furnace():
    """T1: power sampler, rho in {0.5, 0.9, 1}, b in {0, 1, 4}, RR off / on (rr_start 2, rr_pmax 0.95), with
    T5's counters.  T2, rho = 0: every pixel of every frame is L_e exactly (zero variance), no shadow ray,
    one BSDF ray per pixel at x_1 (vanilla's rule), no vertex after x_1 (vis_queries = N).  One compiled
    frame for all of it."""
    _check_grid(_furnace_grid(FAST_GRID))
    cfg, sc, accel = _furnace_setup("power")
    for b, rr in ((0, False), (1, False), (4, True), (8, True)):
        p = render.make_params(7, cfg, pt={"bounces": b, "rr": rr, "rr_start": 2})
        (_m, lo, hi, _nf), tot = frame_means(cfg, with_albedo(sc, 0.0), accel, p, jnp.uint32(0))
        assert np.all(np.asarray(lo) == 1.0) and np.all(np.asarray(hi) == 1.0), b
        n = FRAMES * N_PX
        assert (int(tot.shadow_rays), int(tot.vis_queries), int(tot.rays)) == (0, n, 2 * n), b


@pytest.mark.slow
@pytest.mark.stat(1)
def test_T1_furnace_full_grid():
    """Samplers uniform / power / light_bvh x rho x b in {0, 1, 4, 8} x (RR off, on with pmax 0.95, on with 1)."""
    _check_grid(_furnace_grid(FULL_GRID))


# ---------------------------------------------------------------------------------------------------
# T3: b = 0 is vanilla, bit for bit


def _env_scene():
    from test_vanilla import floor_scene

    h, w = 16, 32
    m = np.random.default_rng(4).uniform(0.0, 2.0, (h, w, 3))
    return floor_scene(emitter=((-1, 3, -1), (1, 3, -1), (1, 3, 1), (-1, 3, 1)), env=Environment(map=m))


def _t3_scene(name):
    return _env_scene() if name == "envmap_floor" else load_scene(name)


def _frames_equal(scene, sampler, seeds=(0, 1, 2), res=12, pt_static=None):
    cv = render.RenderConfig(variant="vanilla", sampler=sampler, width=res, height=res)
    cp = render.RenderConfig(variant="pt", sampler=sampler, width=res, height=res, pt=pt_static)
    sc = render.prepare(scene, cp)
    accel = build_accel(sc)
    for seed in seeds:
        _, Lv, sv = render.frame(cv, sc, accel, FrameState(), render.make_params(seed, cv), jnp.uint32(seed + 2))
        # RR on from x_3 (the default): it never acts at b = 0
        _, Lp, sp = render.frame(cp, sc, accel, FrameState(), render.make_params(seed, cp, pt={"bounces": 0}),
                                 jnp.uint32(seed + 2))
        assert np.array_equal(np.asarray(Lv), np.asarray(Lp)), (scene.name, sampler, seed)
        for k in render.STAT_FIELDS:
            assert int(getattr(sv, k)) == int(getattr(sp, k)), (scene.name, sampler, seed, k)


T3_FAST = [("cornell_1al", "power"), ("cornell_1pl", "uniform"), ("cornell_32pl", "light_bvh"),
           ("envmap_floor", "pdf_mipmap")]
T3_SLOW = [(s, smp) for s in ("cornell_1al", "cornell_1pl", "cornell_32pl", "cornell_3al", "cornell_glossy",
                              "sponza_proxy", "envmap_floor") for smp in ("uniform", "power", "light_bvh", "pdf_mipmap")
           if (s, smp) not in T3_FAST]


@pytest.mark.parametrize("scene,sampler", T3_FAST, ids=[f"{a}-{b}" for a, b in T3_FAST])
def test_T3_b0_equals_vanilla_bit_for_bit(scene, sampler):
    _frames_equal(_t3_scene(scene), sampler)


@pytest.mark.slow
@pytest.mark.parametrize("scene,sampler", T3_SLOW, ids=[f"{a}-{b}" for a, b in T3_SLOW])
def test_T3_b0_equals_vanilla_every_scene_and_sampler(scene, sampler):
    _frames_equal(_t3_scene(scene), sampler)


@pytest.mark.slow
def test_T3_max_bounces_0_build_equals_vanilla():
    _frames_equal(load_scene("cornell_1al"), "power", pt_static=PTStatic(0))


# ---------------------------------------------------------------------------------------------------
# T4: no recompiles; the image of b does not depend on the static capacity


def test_T4_T13_no_recompiles_and_determinism():
    """T4: every traced pt knob (b 0..8, rr, rr_start, rr_pmax, only_bounce) and the seed and frame compile nothing new.
    T13: same config and seed, same bits (image and counters); another seed, another image."""
    c = K.configure("pt", {"sampler": "power"}, 12, 12)
    cfg = c.cfg
    sc = render.prepare(load_scene("cornell_1al"), cfg)
    accel = build_accel(sc)
    render.frame(cfg, sc, accel, FrameState(), render.make_params(0, cfg), jnp.uint32(0))
    n0 = render.frame._cache_size()
    images = set()
    for b in range(9):
        for i, kw in enumerate(({"rr": False}, {"rr": True, "rr_start": 1, "rr_pmax": 0.5},
                                {"rr": True, "rr_start": 4, "rr_pmax": 1.0, "only_bounce": b - 1})):
            p = render.make_params(3 * b + i, cfg, pt={"bounces": b, **kw})
            _, L, _ = render.frame(cfg, sc, accel, FrameState(), p, jnp.uint32(b + 1))
            images.add(np.asarray(L).tobytes())
    assert render.frame._cache_size() == n0
    assert len(images) == 27
    # the roulette's knobs reach the frame: same seed, RR off vs on from x_1
    same = [np.asarray(render.frame(cfg, sc, accel, FrameState(), render.make_params(1, cfg, pt={"bounces": 2, **kw}),
                                    jnp.uint32(1))[1]) for kw in ({"rr": False}, {"rr": True, "rr_start": 1})]
    assert not np.array_equal(*same)
    assert render.frame._cache_size() == n0
    # T13 (render() on the same compiled frame)
    c = K.configure("pt", {"pt.bounces": 2, "pt.rr_start": 2}, 12, 12, seed=3)
    assert c.cfg == cfg
    r1 = render.render(sc, c.cfg, 3, seed=3, params=c.params, timing=False, accel=accel)
    r2 = render.render(sc, c.cfg, 3, seed=3, params=c.params, timing=False, accel=accel)
    assert r1.image_hash == r2.image_hash and r1.stats_hash == r2.stats_hash
    c4 = K.configure("pt", {"pt.bounces": 2, "pt.rr_start": 2}, 12, 12, seed=4)
    assert render.render(sc, c4.cfg, 3, seed=4, params=c4.params, timing=False, accel=accel).image_hash != r1.image_hash
    assert r1.stats["nonfinite"] == 0 and r1.stats["rays_per_px"] > 3.0
    assert render.frame._cache_size() == n0


@pytest.mark.slow
def test_T4_image_of_b_independent_of_max_bounces():
    scene = load_scene("cornell_1al")
    out = []
    for mb in (3, 8):
        cfg = render.RenderConfig(variant="pt", width=8, height=8, pt=PTStatic(mb))
        sc = render.prepare(scene, cfg)
        accel = build_accel(sc)
        _, L, s = render.frame(cfg, sc, accel, FrameState(), render.make_params(4, cfg, pt={"bounces": 3}),
                               jnp.uint32(9))
        out.append((np.asarray(L), [int(getattr(s, k)) for k in render.STAT_FIELDS]))
    assert np.array_equal(out[0][0], out[1][0]) and out[0][1] == out[1][1]


# ---------------------------------------------------------------------------------------------------
# knobs; references


@pytest.mark.parametrize("kv,key", [
    ({"pt.bounces": 9}, "pt.bounces"), ({"pt.bounces": 3, "pt.max_bounces": 2}, "pt.bounces"),
    ({"pt.rr_pmax": 0.0}, "pt.rr_pmax"), ({"pt.rr_pmax": 1.01}, "pt.rr_pmax"), ({"pt.rr_pmax": -0.5}, "pt.rr_pmax"),
    ({"pt.max_bounces": 65}, "pt.max_bounces"), ({"pt.rr": 1}, "pt.rr"), ({"pt.rr_start": 0}, "pt.rr_start"),
])
def test_bad_pt_config_names_the_key(kv, key):
    with pytest.raises(K.KnobError) as ei:
        K.configure("pt", kv, 8, 8)
    assert ei.value.key == key and str(ei.value).startswith(f"{key}=")


def test_pt_knobs_round_trip_and_other_integrators_refuse_them():
    c = K.configure("pt", {"pt.bounces": 2, "pt.rr": True, "pt.rr_pmax": 0.9, "sampler": "light_bvh"}, 8, 8)
    eff = dict(c.effective)
    assert eff.pop("pt.rr_pmax") == pytest.approx(0.9, rel=1e-6)  # a float32 leaf read back
    assert eff == {"sampler": "light_bvh", "pt.max_bounces": 8, "pt.bounces": 2, "pt.rr": True, "pt.rr_start": 3,
                   "pt.only_bounce": -1, "pt.di_secondary": "vanilla", "pt.di_primary": "vanilla",
                   "pt.compact": False, "pt.cv.mode": "off", "camera_orbit": 0.0}  # ris and cv.* knobs: inert
    # knobs made inert by the values they are given are left out of the effective values (the row and the
    # run's hash), so a sweep over rr_start / rr_pmax at pt.rr = false renders such a run once
    off = K.configure("pt", {"pt.rr": False, "pt.rr_pmax": 0.9, "pt.rr_start": 5}, 8, 8).effective
    assert off == K.configure("pt", {"pt.rr": False}, 8, 8).effective and "pt.rr_start" not in off
    assert c.cfg.pt == PTStatic(8) and c.cfg.sampler == "light_bvh"
    assert K.configure("pt", {"pt.max_bounces": 2}, 8, 8).effective["pt.bounces"] == 2  # default b capped
    assert not any(k.startswith("pt.") for k in K.configure("vanilla", {}, 8, 8).effective)
    with pytest.raises(K.KnobError, match="vanilla does not consume it"):
        K.configure("vanilla", {"pt.bounces": 1}, 8, 8)
    pending = {k.key for k in K.registry().values() if k.owner == "pending"}
    assert {"pt.bounces", "pt.max_bounces", "pt.rr", "pt.only_bounce", "pt.di_secondary"}.isdisjoint(pending)
    with pytest.raises(render.ConfigError, match="pt.bounces"):
        render.make_params(0, render.RenderConfig(variant="pt", pt=PTStatic(1)), pt={"bounces": 2})


def test_reference_key_gains_integrator_and_b():
    scene = load_scene("cornell_1al")
    di = R.reference_key(scene, 8, 8, 16)
    assert di == R.reference_key(scene, 8, 8, 16, integrator="vanilla", bounces=3)  # DI keys keep their form
    pts = {R.reference_key(scene, 8, 8, 16, integrator="pt", bounces=b) for b in (0, 1, 4)}
    assert len(pts) == 3 and di not in pts
    with pytest.raises(ValueError, match="integrator"):
        R.ensure_reference(scene, 4, 4, spp=4, integrator="bdpt")


@pytest.mark.slow
def test_pt_reference_renders_and_caches(results_dir):
    scene = load_scene("cornell_1al")
    m0, _, p0 = R.ensure_reference(scene, 6, 6, spp=16, results_dir=results_dir, integrator="pt", bounces=0)
    m2, _, p2 = R.ensure_reference(scene, 6, 6, spp=16, results_dir=results_dir, integrator="pt", bounces=2)
    again, _, p2b = R.ensure_reference(scene, 6, 6, spp=16, results_dir=results_dir, integrator="pt", bounces=2)
    di, _, pd = R.ensure_reference(scene, 6, 6, spp=16, results_dir=results_dir)
    assert len({p0, p2, pd}) == 3 and p2b == p2 and np.array_equal(m2, again)
    assert np.array_equal(m0, di)  # pt at b = 0 is vanilla, frame by frame
    assert m2.mean() > m0.mean()  # indirect light adds energy
