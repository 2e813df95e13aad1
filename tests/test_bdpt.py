"""Bidirectional path tracing ``bdpt`` (pathtracing.md §5, §7): T1 closed-cube furnace, T12 bdpt = pt in
expectation per pixel (independent seeds) and the MIS weights of one path summing to one, T13 determinism, a
positive control that the T12 z-test does reject a wrong estimator, and the bdpt knobs' error messages.

Statistical tests (each states its false-alarm rate): every z-test below is two-sided; a test function's
comparisons are Sidak-corrected to the family-wise rate ``ALPHA`` = 0.01 (tests/conftest.py).  Per-pixel
tests compare the mean of F one-spp frames of bdpt (seed A) with pt's (seed B, ``pt.rr`` off: the reference
convention) with z = (m_a - m_b) / sqrt(s_a^2 / F + s_b^2 / F): the two images share no random numbers (the
seeds differ, and bdpt's light paths draw a stream pt never draws).  The positive controls are power tests:
they must reject (their false failure is a miss, not a false alarm, and is not counted in ALPHA).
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

from conftest import ALPHA
from test_pt import FRAMES, _z_crit, frame_means, furnace, truth, with_albedo

RES = 8  # T12's image: 8 x 8 = 64 pixels x 3 channels per case
MAXB = 3  # the static capacity pt.max_bounces of every T12 build (b = 0, 1, 3 traced on one program)


# ---------------------------------------------------------------------------------------------------
# MIS: the ratio walk against the direct formula, weights summing to one


def _strategies(k, lt):
    """s of the strategies of a k-edge path: t = k + 1 - s >= 2, and t = 1 (s = k) with light tracing (not at k = 1:
    s = t = 1 is no strategy, as in pbrt)."""
    return list(range(k + 1 if lt and k >= 2 else k))


def _direct_weights(pL, pC, beta, delta, lt=False, count=1.0):
    """w_s = (n_s p_s)^beta / sum_i (n_i p_i)^beta for a path of k edges, vertices v_0 (on the light) ... v_k (= x_0):
    p_s = prod_{i<s} pL[i] prod_{s<=i<k} pC[i] (x_0's own density is common to every strategy), strategies
    ``_strategies(k, lt)``, s = 0 impossible for a delta light; n_s = ``count`` for the t = 1 strategy (s = k), else
    1 (Veach's sample counts: ``bdpt.light_paths``)."""
    k = pL.shape[-1] - 1  # pL, pC: (N, k + 1), column k (= x_0) unused
    ss = _strategies(k, lt)
    ps = np.stack([np.prod(pL[:, :s], axis=1) * np.prod(pC[:, s:k], axis=1) * (count if s == k else 1.0)
                   for s in ss], axis=1)
    ok = np.array([not (delta and s == 0) for s in ss])
    q = np.where(ok, ps ** beta, 0.0)
    return q / q.sum(axis=1, keepdims=True), ok


def _ratio_walk_weights(pL, pC, beta, delta, lt=False, count=1.0):
    """The same weights through ``bdpt.mis_weight`` in the integrator's layout: camera vertex x_m = v_{k-m}
    (cf[m] = pC[k-m], cr[m] = pL[k-m]), light vertex y_i = v_i (lf[i] = pL[i], lr[i] = pC[i])."""
    n, kp1 = pL.shape
    k = kp1 - 1
    T, S = k + 3, k + 1  # spare columns: entries past x_{t-1} / y_{s-1} must be ignored
    out = []
    for s in _strategies(k, lt):
        t = k + 1 - s
        cf = np.full((n, T), 7.0)  # garbage outside the strategy's vertices
        cr = np.full((n, T), 0.3)
        for m in range(t):
            cf[:, m], cr[:, m] = pC[:, k - m], pL[:, k - m]
        lf = np.full((n, S), 5.0)
        lr = np.full((n, S), 0.2)
        for i in range(s):
            lf[:, i], lr[:, i] = pL[:, i], pC[:, i]
        w = BD.mis_weight(jnp.asarray(cf, jnp.float32), jnp.asarray(cr, jnp.float32), jnp.int32(t),
                          jnp.asarray(lf, jnp.float32), jnp.asarray(lr, jnp.float32), jnp.int32(s),
                          jnp.full((n,), delta), jnp.asarray(beta == 2), cam_lo=1 if lt else 2,
                          lt_count=jnp.float32(count))
        out.append(np.asarray(w, np.float64))
    return np.stack(out, axis=1)


@pytest.mark.parametrize("beta,delta,lt,count", [c + (1.0,) for c in itertools.product((1, 2), (False, True),
                                                                                         (False, True))] +
                         [(1, False, True, 0.25), (2, True, True, 0.0625)])
def test_T12_mis_weights_sum_to_one_on_random_paths(beta, delta, lt, count):
    """Random paths of 1 ... 8 edges with pdfs log-uniform over 6 decades: the ratio walk's weights equal the
    direct p_s^beta / sum p_i^beta to 1e-5 (float32 products of up to 8 ratios) and sum to 1 +- 1e-5 over the
    strategies of each path (t = 1 among them with light tracing, ``lt``, with the sample count ``count`` of
    ``bdpt.light_paths``); a delta light's s = 0 weight is 0; k = 1 (s + t = 2) is 1."""
    rng = np.random.default_rng(100 * beta + delta + 10 * lt)
    for k in range(1, 9):
        if delta and k == 1:
            continue  # a directly seen point light does not exist
        pL = 10.0 ** rng.uniform(-3, 3, (512, k + 1))
        pC = 10.0 ** rng.uniform(-3, 3, (512, k + 1))
        w = _ratio_walk_weights(pL, pC, beta, delta, lt, count)
        want, ok = _direct_weights(pL, pC, beta, delta, lt, count)
        w = np.where(ok, w, 0.0)  # a strategy that cannot sample the path contributes nothing
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5, err_msg=f"k={k}")
        np.testing.assert_allclose(w, want, atol=1e-5, err_msg=f"k={k}")
        if k == 1:
            assert np.all(w == 1.0)


# ---------------------------------------------------------------------------------------------------
# T1: the furnace (test_pt's closed emissive cube)


@functools.lru_cache(maxsize=None)
def _furnace_setup(lt: bool = False):
    cfg = render.RenderConfig(variant="bdpt", width=16, height=16, pt=PTStatic(4),
                              bdpt=BD.BDPTStatic(light_tracing=lt))
    sc = render.prepare(furnace(name="bdpt_furnace"), cfg)
    return cfg, sc, build_accel(sc)


FURNACE_GRID = [(rho, b, beta, False) for rho, b, beta in itertools.product((0.5, 0.9, 1.0), (0, 1, 3), (1, 2))] + \
    [(rho, b, beta, True) for rho, b, beta in ((0.5, 1, 1), (0.9, 3, 1), (0.9, 3, 2), (1.0, 1, 2))]


@pytest.mark.stat(1)
def test_T1_furnace():
    """rho in {0.5, 0.9, 1} x b in {0, 1, 3} x mis_beta in {1, 2}, and 4 cases with two-sided emitters (the
    light subpath's side choice: half of them leave the cube): the image mean of 256 frames (16 x 16) against
    L_e (1 - rho^{b+2}) / (1 - rho) (rho = 1: b + 2); z from the per-frame spread, Sidak over the 22 cases at
    ALPHA (|z| < 3.50; the spec's fixed |z| < 5 is looser).  Counters: shadow rays <= visibility
    queries, and at least one BSDF ray per pixel per vertex x_1 ... x_{b+1} (rays - N - shadow)."""
    cfg, sc, accel = _furnace_setup()
    res = []
    for i, (rho, b, beta, two) in enumerate(FURNACE_GRID):
        p = render.make_params(2000 + i, cfg, pt={"bounces": b}, bdpt={"mis_beta": beta})
        s = with_albedo(sc, rho)
        if two:  # two-sided emitters: inside the cube nothing changes, but half the light paths leave it
            s = s.replace(light_two_sided=jnp.ones_like(s.light_two_sided))
        (m, _lo, _hi, nf), tot = frame_means(cfg, s, accel, p, jnp.uint32(0))
        assert int(np.sum(nf)) == 0
        n = FRAMES * 16 * 16
        # every lane's camera path lives to x_{b+1} in the closed cube: >= one BSDF ray per live vertex
        assert int(tot.rays) - n - int(tot.shadow_rays) >= n * (b + 1)
        assert 0 < int(tot.shadow_rays) <= int(tot.vis_queries)
        m = np.asarray(m, np.float64)
        t = truth(rho, b)
        res.append(((rho, b, beta, two), m.mean(), t, (m.mean() - t) / (m.std(ddof=1) / np.sqrt(len(m)))))
    zc = _z_crit(len(res))
    bad = [r for r in res if not abs(r[3]) < zc]
    print("bdpt furnace |z| max %.2f" % max(abs(r[3]) for r in res), [(c, round(z, 2)) for c, _, _, z in res])
    assert not bad, (f"|z| >= {zc:.2f}", bad)


LT_FURNACE_GRID = [(0.5, 0, 1, 1.0), (0.5, 1, 1, 1.0), (0.9, 3, 1, 1.0), (0.9, 3, 2, 1.0), (1.0, 1, 2, 1.0),
                   (0.9, 3, 1, 0.25), (0.5, 1, 2, 0.1)]  # rho, b, mis_beta, bdpt.light_paths
RR_FURNACE_GRID = [(0.5, 3, 2, 0.95), (1.0, 3, 1, 0.95), (1.0, 3, 1, 1.0), (0.9, 3, 3, 0.5)]  # rho, b, start, pmax


@pytest.mark.stat(1)
def test_T1_furnace_with_russian_roulette():
    """The furnace with ``bdpt.rr`` (rho, b, rr_start, rr_pmax in ``RR_FURNACE_GRID``; rho = 1 with rr_pmax 0.95 and
    1: roulette where nothing absorbs) against L_e (1 - rho^{b+2}) / (1 - rho): Sidak over the 4 cases at ALPHA
    (|z| < 3.02)."""
    cfg, sc, accel = _furnace_setup()
    res = []
    for i, (rho, b, start, pmax) in enumerate(RR_FURNACE_GRID):
        p = render.make_params(4000 + i, cfg, pt={"bounces": b}, bdpt={"rr": True, "rr_start": start, "rr_pmax": pmax})
        (m, _lo, _hi, nf), _tot = frame_means(cfg, with_albedo(sc, rho), accel, p, jnp.uint32(0))
        assert int(np.sum(nf)) == 0
        m = np.asarray(m, np.float64)
        t = truth(rho, b)
        res.append(((rho, b, start, pmax), (m.mean() - t) / (m.std(ddof=1) / np.sqrt(len(m)))))
    zc = _z_crit(len(res))
    print("bdpt roulette furnace", [(c, round(z, 2)) for c, z in res], f"crit {zc:.2f}")
    assert all(abs(z) < zc for _, z in res), res


@pytest.mark.stat(1)
def test_T1_furnace_with_light_tracing():
    """The closed-cube furnace with ``bdpt.light_tracing`` (rho, b, mis_beta, light_paths in ``LT_FURNACE_GRID``):
    every light vertex is splatted to the camera, so the image mean tests the splat's normalisation over the whole
    screen, with M = N and with fewer light paths (the splat weight N / M, the t = 1 strategy's MIS count M / N).
    Image mean of 256 frames against L_e (1 - rho^{b+2}) / (1 - rho), Sidak over the 7 cases at ALPHA (|z| <
    3.19)."""
    cfg, sc, accel = _furnace_setup(True)
    res = []
    for i, (rho, b, beta, f) in enumerate(LT_FURNACE_GRID):
        p = render.make_params(3000 + i, cfg, pt={"bounces": b}, bdpt={"mis_beta": beta, "light_paths": f})
        (m, _lo, _hi, nf), tot = frame_means(cfg, with_albedo(sc, rho), accel, p, jnp.uint32(0))
        assert int(np.sum(nf)) == 0 and 0 < int(tot.shadow_rays) <= int(tot.vis_queries)
        m = np.asarray(m, np.float64)
        t = truth(rho, b)
        res.append(((rho, b, beta, f), m.mean(), t, (m.mean() - t) / (m.std(ddof=1) / np.sqrt(len(m)))))
    zc = _z_crit(len(res))
    print("bdpt light-tracing furnace", [(c, round(z, 2)) for c, _, _, z in res], f"crit {zc:.2f}")
    assert all(abs(r[3]) < zc for r in res), res


def test_T2_black_albedo_is_exact():
    """rho = 0: every pixel of every frame is L_e = 1 exactly (no scattering: every strategy with s >= 1 or
    t >= 3 carries an albedo factor 0)."""
    cfg, sc, accel = _furnace_setup()
    p = render.make_params(7, cfg, pt={"bounces": 3})
    (_m, lo, hi, _nf), _tot = frame_means(cfg, with_albedo(sc, 0.0), accel, p, jnp.uint32(0))
    assert np.all(np.asarray(lo) == 1.0) and np.all(np.asarray(hi) == 1.0)


# ---------------------------------------------------------------------------------------------------
# T12: bdpt = pt in expectation, per pixel


@functools.lru_cache(maxsize=None)
def _setup(variant: str, scene: str, max_bounces: int = MAXB, lt: bool = False):
    extra = {"bdpt": BD.BDPTStatic(light_tracing=lt)} if variant == "bdpt" else {}
    cfg = render.RenderConfig(variant=variant, width=RES, height=RES, pt=PTStatic(max_bounces), **extra)
    sc = render.prepare(load_scene(scene), cfg)
    return cfg, sc, build_accel(sc)


CHUNK = 8192  # frames per compiled accumulate call (float32 sums stay short; the host adds chunks in float64)


def pixel_moments(cfg, sc, accel, params, frames: int):
    """((mean, unbiased variance) (H, W, 3), counters summed) of ``frames`` one-spp frames from a fresh state: float32
    sums per chunk of ``CHUNK`` frames, float64 across chunks; no frame may hold a non-finite value."""
    st, S, S2, tot = render.init_state(cfg, sc), 0.0, 0.0, None
    for f0 in range(0, frames, CHUNK):
        st, s1, s2, t = render.accumulate(cfg, sc, accel, st, params, jnp.uint32(f0), min(CHUNK, frames - f0))
        assert int(t.nonfinite) == 0
        S, S2 = S + np.asarray(s1, np.float64), S2 + np.asarray(s2, np.float64)
        tot = t if tot is None else jax.tree.map(lambda a, b: a + b, tot, t)
    m = S / frames
    return (m, np.maximum(S2 / frames - m * m, 0.0) * frames / (frames - 1)), tot


@functools.lru_cache(maxsize=None)
def _moments(variant: str, scene: str, b: int, frames: int, seed: int, beta: int = 1, lt: bool = False):
    """Per-pixel mean and unbiased variance (H, W, 3) of ``frames`` one-spp frames (``lt``: bdpt with light
    tracing)."""
    cfg, sc, accel = _setup(variant, scene, MAXB, lt)
    kw = {"pt": {"bounces": b, "rr": False}} if variant == "pt" else {"pt": {"bounces": b}, "bdpt": {"mis_beta": beta}}
    return pixel_moments(cfg, sc, accel, render.make_params(seed, cfg, **kw), frames)[0]


def _pixel_z(a, b, frames):
    (ma, va), (mb, vb) = a, b
    se = np.sqrt(va / frames + vb / frames)
    return np.where(se > 0, (ma - mb) / np.where(se > 0, se, 1.0), np.where(ma == mb, 0.0, np.inf))


def _t12(scene, bs, frames, beta=1, lt=False):
    """[(b, max |z|, z)] of bdpt (seed 101 + b, + 10 for the power heuristic, + 50 with light tracing) vs pt (seed
    202 + b) per pixel and channel."""
    out = []
    for b in bs:
        z = _pixel_z(_moments("bdpt", scene, b, frames, 101 + b + 10 * (beta - 1) + 50 * lt, beta, lt),
                     _moments("pt", scene, b, frames, 202 + b), frames)
        out.append((b, float(np.max(np.abs(z))), z))
    return out


def _check_t12(res, n_cases_family):
    zc = _z_crit(n_cases_family)
    print("T12 max |z| per b:", [(b, round(m, 2)) for b, m, _ in res], f"crit {zc:.2f}")
    bad = [(b, m) for b, m, _ in res if not m < zc]
    assert not bad, (f"|z| >= {zc:.2f}", bad)


T12_FRAMES = 2048  # 8 x 8 x 2048: the frame spreads are heavy-tailed (small lights, 1/r^2); 1024 was too few


@pytest.mark.stat(1)
def test_T12_bdpt_equals_pt_per_pixel_cornell_1al():
    """cornell_1al at b = 0, 1, 3 (balance heuristic): 3 x 64 pixels x 3 channels, Sidak over the 576
    comparisons at ALPHA (|z| < 4.30)."""
    res = _t12("cornell_1al", (0, 1, 3), T12_FRAMES)
    _check_t12(res, 3 * RES * RES * 3)


SLOW_FRAMES = 8192  # cornell_1pl's point light near the ceiling makes the tails heavier (4096: max |z| 4.3 once)


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("scene", ["cornell_3al", "cornell_1pl", "cornell_glossy"])
def test_T12_bdpt_equals_pt_per_pixel_slow(scene):
    """cornell_3al, cornell_1pl (a delta light: s = 0 impossible, the y_0 ratio dropped) and cornell_glossy (GGX:
    pdf(wo -> wi) != pdf(wi -> wo), so the reverse pdfs' direction matters) at b = 0, 1, 3 with
    the balance heuristic and b = 1, 3 with the power heuristic (its own bdpt seeds): 5 x 192 comparisons per
    scene, Sidak at ALPHA (|z| < 4.41)."""
    res = _t12(scene, (0, 1, 3), SLOW_FRAMES, beta=1) + _t12(scene, (1, 3), SLOW_FRAMES, beta=2)
    _check_t12(res, 5 * RES * RES * 3)


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("lt", [False, True])
def test_T12_every_light_type_slow(lt):
    """test_rng's scene with an emissive quad, a point light, the sun and a sky (every light starts light subpaths)
    at b = 2, light tracing off and on: bdpt vs pt per pixel, 192
    comparisons per case (its own stat test), Sidak at ALPHA (|z| < 4.04)."""
    from test_rng import _scene

    out = []
    for variant, seed in (("bdpt", 31 + 10 * lt), ("pt", 32)):
        extra = {"bdpt": BD.BDPTStatic(light_tracing=lt)} if variant == "bdpt" else {}
        cfg = render.RenderConfig(variant=variant, width=RES, height=RES, pt=PTStatic(MAXB), **extra)
        sc = render.prepare(_scene(), cfg)
        accel = build_accel(sc)
        kw = {"pt": {"bounces": 2, "rr": False}} if variant == "pt" else {"pt": {"bounces": 2}}
        _st, S, S2, tot = render.accumulate(cfg, sc, accel, render.init_state(cfg, sc),
                                            render.make_params(seed, cfg, **kw), jnp.uint32(0), SLOW_FRAMES)
        assert int(tot.nonfinite) == 0
        S, S2 = np.asarray(S, np.float64), np.asarray(S2, np.float64)
        m = S / SLOW_FRAMES
        out.append((m, np.maximum(S2 / SLOW_FRAMES - m * m, 0.0) * SLOW_FRAMES / (SLOW_FRAMES - 1)))
    z = _pixel_z(out[0], out[1], SLOW_FRAMES)
    _check_t12([(2, float(np.max(np.abs(z))), z)], RES * RES * 3)


@pytest.mark.stat(1)
def test_T12_fewer_light_paths_equal_pt():
    """``bdpt.light_paths`` = 0.25 (M = 16 light paths for 64 pixels: four pixels share each, the splats weigh N / M
    and light tracing's MIS count is M / N) on cornell_1al at b = 1, 3, light tracing off and on: bdpt vs pt per
    pixel, 4 x 192 comparisons, Sidak at ALPHA (|z| < 4.36); and the light walk traces about a quarter of the rays."""
    res, rays = [], {}
    for lt in (False, True):
        cfg, sc, accel = _setup("bdpt", "cornell_1al", MAXB, lt)
        for b in (1, 3):
            for f in ((0.25, 1.0) if b == 3 and not lt else (0.25,)):
                p = render.make_params(700 + b + 10 * lt, cfg, pt={"bounces": b}, bdpt={"light_paths": f})
                mv, tot = pixel_moments(cfg, sc, accel, p, T12_FRAMES)
                if f == 0.25:
                    z = _pixel_z(mv, _moments("pt", "cornell_1al", b, T12_FRAMES, 202 + b), T12_FRAMES)
                    res.append(((b, lt), float(np.max(np.abs(z))), z))
                if b == 3 and not lt:
                    rays[f] = int(tot.rays) - int(tot.shadow_rays)  # camera + BSDF rays of both walks
    _check_t12(res, 4 * RES * RES * 3)
    pt_tot = pixel_moments(*_setup("pt", "cornell_1al"), render.make_params(
        1, _setup("pt", "cornell_1al")[0], pt={"bounces": 3, "rr": False}), T12_FRAMES)[1]
    # the camera walks trace about pt's rays (same b, no roulette; only escapes through the box's open front differ):
    # the rest is the light walks'; a quarter of the light paths trace about a quarter of their rays
    light = {f: r - (int(pt_tot.rays) - int(pt_tot.shadow_rays)) for f, r in rays.items()}
    assert 0.2 < light[0.25] / light[1.0] < 0.3, light


def _near_ceiling_scene():
    """Sixteen small up-facing emissive quads (6 cm) 0.4 m below a 6 x 6 m ceiling, a floor, the camera below the
    emitters looking up (vfov 60): the ceiling sees the near emitters at grazing angles, where shadow rays that kept
    the un-offset direction crossed the emitter's own plane (session 14; ``geometry.shadow_ray``)."""
    from restirjax.scene.proxies import _Mesh
    from restirjax.scene.scene import CameraSpec, Material, make_scene

    m = _Mesh()
    m.add(np.array([[-3, 3, -3], [3, 3, -3], [3, 3, 3], [-3, 3, 3]], float), np.array([[0, 1, 2], [0, 2, 3]]), 0)
    m.add(np.array([[-3, 0, -3], [-3, 0, 3], [3, 0, 3], [3, 0, -3]], float), np.array([[0, 1, 2], [0, 2, 3]]), 1)
    r = 0.03
    for x in np.linspace(-1.5, 1.5, 4):
        for z in np.linspace(-1.5, 1.5, 4):
            q = np.array([[-r, 0, -r], [r, 0, -r], [r, 0, r], [-r, 0, r]]) + np.array([x, 2.6, z])
            m.add(q, np.array([[0, 2, 1], [0, 3, 2]]), 2)  # normal +y: the emitters light the ceiling
    v, f, fm = m.arrays()
    mats = [Material((0.7, 0.66, 0.6)), Material((0.5, 0.4, 0.3)), Material((0.9,) * 3, emission=(95.0, 68.0, 34.0))]
    return make_scene(v, f, fm, mats, CameraSpec(origin=(0, 1.6, -2.8), target=(0, 2.2, 1.0), vfov_deg=60.0),
                      name="near_ceiling")


@pytest.mark.slow
def test_light_tracing_near_field_direct_light_matches_pt():
    """Light tracing alone (s = 2, t = 1) against pt at bounce 0 on ``_near_ceiling_scene``: the image means of 8192
    frames at 16 x 16 (standard errors from 8 chunk means) must agree within 5 standard errors (|z| < 5: a
    false-alarm rate below 1e-6 for a normal z).  The numerical integral of the direct light (8 x 8 points per emitter,
    64 jittered rays per pixel) is 0.0820.  Before ``geometry.shadow_ray`` aimed the ray at the light point, pt gave
    0.0580 here (light tracing +39.9 %, z 87); measured since: lt 0.08112, pt 0.08088 (z 0.9)."""
    means = {}
    sc0 = _near_ceiling_scene()
    for label, variant, extra, kw in (
            ("pt", "pt", {"sampler": "power"}, {"pt": {"bounces": 0, "rr": False, "only_bounce": 0}}),
            ("lt", "bdpt", {"bdpt": BD.BDPTStatic(light_tracing=True)},
             {"pt": {"bounces": 0, "only_bounce": 0}, "bdpt": {"only_s": 2}})):
        cfg = render.RenderConfig(variant=variant, width=16, height=16, pt=PTStatic(1), **extra)
        sc = render.prepare(sc0, cfg)
        accel = build_accel(sc)
        p = render.make_params(9 if label == "lt" else 5, cfg, **kw)
        st, chunk = render.init_state(cfg, sc), []
        for c in range(8):
            st, S, _S2, _t = render.accumulate(cfg, sc, accel, st, p, jnp.uint32(c * 1024), 1024)
            chunk.append(float(np.asarray(S, np.float64)[..., 0].mean()) / 1024)
        means[label] = (np.mean(chunk), np.std(chunk, ddof=1) / np.sqrt(len(chunk)))
    (a, sa), (b, sb) = means["lt"], means["pt"]
    z = (a - b) / np.hypot(sa, sb)
    print(f"near-field light tracing: lt {a:.5f} pt {b:.5f} ({100 * (a - b) / b:+.2f} %, z {z:.1f})")
    assert abs(z) < 5.0, (a, b, z)


# ---------------------------------------------------------------------------------------------------
# Light subpaths from the sun and the environment (§5: the disk of radius R outside the scene)


def sunlit_block(kind: str):
    """An open scene lit only by infinite lights: an 8 x 8 floor, a 2 x 2 x 1.4 block floating 0.6 above it and a
    wall behind it, lifted as well (no concave corners: a connection strategy alone, at weight 1, carries the
    unclamped G = cos cos / r^2, whose tail at a corner makes the per-pixel z test over-reject; measured: |z| 9 at
    k = 2 with the block on the floor).  ``kind`` = sun_sky: a 2 deg sun and a gradient sky; env_map: an 8 x 16
    equirect map with one bright texel (``env_sample``'s importance sampling)."""
    from restirjax.scene.scene import CameraSpec, Environment, Material, Sun, make_scene

    V, F = [], []

    def quad(*c):
        k = len(V)
        V.extend(c)
        F.extend([[k, k + 1, k + 2], [k, k + 2, k + 3]])
    quad([-4, 0, -4], [-4, 0, 4], [4, 0, 4], [4, 0, -4])
    quad([-1, 2, -1], [1, 2, -1], [1, 2, 1], [-1, 2, 1])
    quad([-1, .6, -1], [1, .6, -1], [1, 2, -1], [-1, 2, -1])
    quad([-1, .6, -1], [-1, 2, -1], [-1, 2, 1], [-1, .6, 1])
    quad([1, .6, -1], [1, .6, 1], [1, 2, 1], [1, 2, -1])
    quad([-4, .6, 3], [4, .6, 3], [4, 3, 3], [-4, 3, 3])
    if kind == "sun_sky":
        lights = {"sun": Sun(direction=(0.4, 1.0, -0.5), radiance=(800.0, 700.0, 600.0), angular_radius_deg=2.0),
                  "env": Environment(zenith=(0.2, 0.3, 0.6), horizon=(0.5, 0.5, 0.5), ground=(0.1, 0.1, 0.1))}
    else:
        m = np.full((8, 16, 3), 0.2)
        m[1, 3], m[5:] = (30.0, 25.0, 20.0), 0.05
        lights = {"env": Environment(map=m)}
    mats = [Material(albedo=(0.7, 0.6, 0.5)), Material(albedo=(0.3, 0.6, 0.8))]
    return make_scene(np.array(V, float), np.array(F), np.array([0, 0] + [1] * 8 + [0, 0]), mats,
                      CameraSpec(origin=(0, 4, -7), target=(0, 0.5, 0)), name="sunlit_block_" + kind, **lights)


@functools.lru_cache(maxsize=None)
def _inf_moments(variant: str, kind: str, b: int, frames: int, seed: int, lt: bool = False, only: int = -1):
    """Per-pixel moments on ``sunlit_block(kind)``: b bounces, or (``only`` = s >= 0) bounce b alone (bdpt: strategy
    s alone)."""
    extra = {"bdpt": BD.BDPTStatic(light_tracing=lt)} if variant == "bdpt" else {}
    cfg = render.RenderConfig(variant=variant, width=RES, height=RES, pt=PTStatic(MAXB), **extra)
    sc = render.prepare(sunlit_block(kind), cfg)
    ob = b if only >= 0 else -1
    kw = {"pt": {"bounces": b, "rr": False, "only_bounce": ob}} if variant == "pt" else \
        {"pt": {"bounces": b, "only_bounce": ob}, "bdpt": {"only_s": only}}
    return pixel_moments(cfg, sc, build_accel(sc), render.make_params(seed, cfg, **kw), frames)


INF_FRAMES = 4096


def _inf_t12(kind):
    res = []
    for b in (0, 1, 3):
        mp = _inf_moments("pt", kind, b, INF_FRAMES, 600 + b)[0]
        for lt in (False, True):
            (mb, _v), tot = _inf_moments("bdpt", kind, b, INF_FRAMES, 610 + b + 5 * lt, lt)
            z = _pixel_z((mb, _v), mp, INF_FRAMES)
            res.append(((b, lt), float(np.max(np.abs(z))), z))
    return res


@pytest.mark.stat(1)
def test_T12_sun_and_sky_light_subpaths_equal_pt():
    """The sun and a gradient sky start light subpaths (the disk start; y_0 a direction, its densities in solid
    angle, the sun without s = 0): bdpt vs pt per pixel at b = 0, 1, 3 with light tracing off and on, 6 x 192
    comparisons, Sidak at ALPHA (|z| < 4.45).  The light paths connect: bdpt traces more rays than pt at b >= 1.
    Positive control (run by hand, not kept): scaling the disk density in NEE's reverse pdf by 3 gives |z| 4.2 to
    14 (weights that no longer sum to one)."""
    res = _inf_t12("sun_sky")
    _check_t12(res, 6 * RES * RES * 3)
    rays = {lt: int(_inf_moments("bdpt", "sun_sky", 1, INF_FRAMES, 611 + 5 * lt, lt)[1].rays) for lt in (False, True)}
    assert rays[True] > rays[False] > int(_inf_moments("pt", "sun_sky", 1, INF_FRAMES, 601)[1].rays)


@pytest.mark.slow
@pytest.mark.stat(1)
def test_T12_env_map_light_subpaths_equal_pt_slow():
    """The equirect map's light subpaths (direction from ``env_sample``, density ``env_pdf``; the escaped ray's s = 0
    weighted by the whole ratio walk): as the sun / sky test, 6 x 192 comparisons, Sidak at ALPHA (|z| < 4.45)."""
    _check_t12(_inf_t12("env_map"), 6 * RES * RES * 3)


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("kind", ["sun_sky", "env_map"])
def test_T12_infinite_light_strategies_alone_slow(kind):
    """The disk start's normalisation without MIS: light tracing alone (y_1 and y_2 of a sun / sky path splatted,
    bounce 0 and 1) and the s = 2 connection alone at bounce 1, each at weight 1 against pt's only_bounce image, per
    2 x 2 pixel block (``_blocks``) and channel: 3 x 48 comparisons, Sidak at ALPHA (|z| < 3.98).  Blocks, because a
    strategy alone is a rare event in a corner pixel (the s = 0 test's failure mode): per pixel, the env map's y_2
    splats gave |z| 5.7 at one corner pixel (bdpt 0.0008 against pt 0.0034 there, image means within 0.1 %, two
    other seeds 2.7 and 3.4)."""
    res = []
    for k, s, lt in ((0, 2, True), (1, 3, True), (1, 2, False)):
        z = _pixel_z(_blocks(_inf_moments("bdpt", kind, k, STRAT_FRAMES, 620 + 10 * k + s, lt, s)[0], 2),
                     _blocks(_inf_moments("pt", kind, k, STRAT_FRAMES, 630 + k, False, 0)[0], 2), STRAT_FRAMES)
        res.append(((k, s), float(np.max(np.abs(z))), z))
    _check_t12(res, 3 * (RES // 2) ** 2 * 3)


@pytest.mark.stat(1)
def test_T12_light_tracing_equals_pt_per_pixel_cornell_1al():
    """bdpt with ``bdpt.light_tracing`` (the t = 1 strategies splatted, and in every MIS denominator) vs pt on
    cornell_1al at b = 0, 1, 3: 576 comparisons, Sidak at ALPHA (|z| < 4.30)."""
    res = _t12("cornell_1al", (0, 1, 3), T12_FRAMES, lt=True)
    _check_t12(res, 3 * RES * RES * 3)


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("scene", ["cornell_1pl", "cornell_glossy"])
def test_T12_light_tracing_equals_pt_per_pixel_slow(scene):
    """Light tracing on the point light (its y_0 a delta vertex) and on GGX (the camera-side reverse pdfs) at b = 1,
    3, balance and power heuristics: 4 x 192 comparisons per scene, Sidak at ALPHA (|z| < 4.35)."""
    res = _t12(scene, (1, 3), SLOW_FRAMES, beta=1, lt=True) + _t12(scene, (1, 3), SLOW_FRAMES, beta=2, lt=True)
    _check_t12(res, 4 * RES * RES * 3)


RR = {"rr": True, "rr_start": 1, "rr_pmax": 0.95}  # roulette from the first surface vertex of both subpaths


@functools.lru_cache(maxsize=None)
def _rr_moments(scene: str, b: int, frames: int, seed: int):
    cfg, sc, accel = _setup("bdpt", scene)
    mv, tot = pixel_moments(cfg, sc, accel, render.make_params(seed, cfg, pt={"bounces": b}, bdpt=RR), frames)
    return mv, int(tot.rays)


@pytest.mark.stat(1)
def test_T12_russian_roulette_equals_pt_per_pixel():
    """``bdpt.rr`` from vertex 1 on both subpaths (rr_pmax 0.95) against pt without roulette (the reference
    convention) on cornell_1al at b = 1 and 3: 384 comparisons, Sidak at ALPHA (|z| < 4.20); bdpt seeds 700 + b.
    Roulette must also trace fewer rays than the same bdpt without it (the frames' ray totals)."""
    res = []
    for b in (1, 3):
        mv, rays = _rr_moments("cornell_1al", b, T12_FRAMES, 700 + b)
        res.append((b, float(np.max(np.abs(z := _pixel_z(mv, _moments("pt", "cornell_1al", b, T12_FRAMES, 202 + b),
                                                             T12_FRAMES)))), z))
        cfg, sc, accel = _setup("bdpt", "cornell_1al")
        _st, _S, _S2, tot = render.accumulate(cfg, sc, accel, render.init_state(cfg, sc),
                                              render.make_params(700 + b, cfg, pt={"bounces": b}), jnp.uint32(0), 64)
        assert rays / T12_FRAMES < int(tot.rays) / 64, (b, rays / T12_FRAMES, int(tot.rays) / 64)
    _check_t12(res, 2 * RES * RES * 3)


def test_T12_positive_control_wrong_b_is_rejected():
    """Power test (must reject): bdpt at b = 1 against pt at b = 0 (one bounce of light too many) with the
    same frames and the same test as T12.  A z-test that cannot see one bounce of indirect light in a Cornell box
    would be vacuous."""
    a = _moments("bdpt", "cornell_1al", 1, T12_FRAMES, 101 + 1)
    b = _moments("pt", "cornell_1al", 0, T12_FRAMES, 202 + 0)
    z = _pixel_z(a, b, T12_FRAMES)
    zc = _z_crit(3 * RES * RES * 3)
    print(f"wrong-b control: max |z| {np.max(np.abs(z)):.1f}, {100 * np.mean(np.abs(z) > zc):.0f} % of the "
          f"comparisons beyond {zc:.2f}")
    assert np.mean(np.abs(z) > zc) > 0.25, (float(np.max(np.abs(z))), float(np.mean(np.abs(z) > zc)))


def test_T12_positive_control_unnormalised_connection_weight_is_rejected(monkeypatch):
    """Power test (must reject): the s >= 2 connections with MIS weight 1 instead of w_{s,t} (the strategies
    of one path then sum to more than one) give a visibly brighter image at b = 1; the T12 z-test against pt
    must reject it.  Built with a capacity (pt.max_bounces = 2) no other test compiles, so the patched
    program stays out of the other tests' jit caches."""
    real = BD.mis_weight

    def broken(cf, cr, t, lf, lr, s, delta_light, beta2, cam_lo=2, lt_count=1.0):
        w = real(cf, cr, t, lf, lr, s, delta_light, beta2, cam_lo, lt_count)
        return jnp.where(jnp.asarray(s) >= 2, 1.0, w)

    monkeypatch.setattr(BD, "mis_weight", broken)
    cfg, sc, accel = _setup("bdpt", "cornell_1al", max_bounces=2)
    p = render.make_params(101, cfg, pt={"bounces": 1})
    try:
        _st, S, S2, _tot = render.accumulate(cfg, sc, accel, render.init_state(cfg, sc), p, jnp.uint32(0),
                                             T12_FRAMES)
    finally:
        render.accumulate.clear_cache()  # the patched program must not serve a later call
    S, S2 = np.asarray(S, np.float64), np.asarray(S2, np.float64)
    m = S / T12_FRAMES
    a = (m, np.maximum(S2 / T12_FRAMES - m * m, 0.0) * T12_FRAMES / (T12_FRAMES - 1))
    z = _pixel_z(a, _moments("pt", "cornell_1al", 1, T12_FRAMES, 202 + 1), T12_FRAMES)
    zc = _z_crit(3 * RES * RES * 3)
    print(f"unnormalised-weight control: max |z| {np.max(np.abs(z)):.1f}, mean z {np.mean(z):.2f}, image "
          f"{100 * (a[0].mean() / _moments('pt', 'cornell_1al', 1, T12_FRAMES, 202 + 1)[0].mean() - 1):+.1f} %")
    assert np.max(np.abs(z)) > zc and np.mean(z) > 1.0, (float(np.max(np.abs(z))), float(np.mean(z)))


# ---------------------------------------------------------------------------------------------------
# T12, per strategy: each strategy alone (weight 1, t >= 2) is pt's only_bounce image of its length


@functools.lru_cache(maxsize=None)
def _only_moments(variant: str, k: int, s: int, frames: int, seed: int, scene: str = "cornell_1al", lt: bool = False):
    """Per-pixel mean and unbiased variance of ``frames`` one-spp frames of bounce k alone (b = k: the image of
    bounce k has the same expectation at every b >= k); bdpt with ``bdpt.only_s`` = s (pt: s unused), ``lt``:
    with light tracing."""
    cfg, sc, accel = _setup(variant, scene, MAXB, lt)
    kw = {"pt": {"bounces": k, "rr": False, "only_bounce": k}} if variant == "pt" else \
        {"pt": {"bounces": k, "only_bounce": k}, "bdpt": {"only_s": s}}
    return pixel_moments(cfg, sc, accel, render.make_params(seed, cfg, **kw), frames)[0]

STRAT_FRAMES = 8192  # per pixel, for s >= 1 and pt
# s = 0 alone is BSDF sampling that must hit cornell_1al's small light, a rare event: at 8192 frames 27 pixels saw no
# hit (mean 0, variance 0: |z| = 22 against pt), and with ~50-100 hits a pixel's z (its own sample variance) is
# skewed like a Poisson count's.  So s = 0 takes 65536 frames and is compared on 2 x 2 pixel blocks (4x the hits;
# the pixels of one frame are independent, so a block's variance is the sum of its pixels' / 16)
S0_FRAMES = 65536
S0_BLOCK = 2
STRATEGIES = [(k, s) for k in range(MAXB) for s in range(k + 2)]  # bounce k = 0 ... 2, s = 0 ... k + 1 (t >= 2)


@pytest.mark.slow
@pytest.mark.stat(1)
def test_T12_each_strategy_alone_matches_pt_only_bounce():
    """cornell_1al (an area light: every strategy samples every path): for bounce k = 0, 1, 2 and each s = 0 ...
    k + 1 (t = k + 3 - s >= 2) bdpt with ``bdpt.only_s`` = s, ``pt.only_bounce`` = k (weight 1: the strategy
    alone) against pt's only_bounce = k image, per pixel and channel (s = 0: per 2 x 2 block, see S0_FRAMES):
    6 x 192 + 3 x 48 comparisons, Sidak at ALPHA (|z| < 4.47).  bdpt seeds 300 + 10 k + s, pt seeds 400 + k: no two
    images share random numbers.  The normal approximation is the weak point of a strategy alone: s = 0 is a rare
    event (hence its frames and blocks, chosen from the failure mode above, not from this outcome's margin), and
    s >= 2 alone carries the connection's unclamped G = cos cos / r^2, heavy-tailed near the box's corners."""
    res = []
    for k, s in STRATEGIES:
        F = S0_FRAMES if s == 0 else STRAT_FRAMES
        a, b = _only_moments("bdpt", k, s, F, 300 + 10 * k + s), _only_moments("pt", k, -1, F, 400 + k)
        if s == 0:
            a, b = _blocks(a, S0_BLOCK), _blocks(b, S0_BLOCK)
        res.append(((k, s), _pixel_z(a, b, F)))
    zc = _z_crit(sum(z.size for _, z in res))
    worst = [(ks, round(float(np.max(np.abs(z))), 2)) for ks, z in res]
    print("per-strategy max |z| ((k, s), |z|):", worst, f"crit {zc:.2f}")
    assert all(m < zc for _, m in worst), (zc, worst)


@pytest.mark.stat(1)
def test_T12_light_tracing_alone_matches_pt_only_bounce():
    """The t = 1 strategy alone (``bdpt.light_tracing``, ``bdpt.only_s`` = k + 2, ``pt.only_bounce`` = k: every light
    vertex y_{k+1} splatted at weight 1) against pt's bounce-k image for k = 0, 1, 2: checks the splat's pixel, its
    normalisation (the camera's We / pdf, one light path per pixel at the default bdpt.light_paths) and its shadow
    ray.  3 x 192 comparisons, Sidak
    at ALPHA (|z| < 4.30); bdpt seeds 500 + k, pt seeds 400 + k (the per-strategy test's pt images)."""
    res = [(k, _pixel_z(_only_moments("bdpt", k, k + 2, STRAT_FRAMES, 500 + k, lt=True),
                        _only_moments("pt", k, -1, STRAT_FRAMES, 400 + k), STRAT_FRAMES)) for k in range(MAXB)]
    zc = _z_crit(MAXB * RES * RES * 3)
    worst = [(k, round(float(np.max(np.abs(z))), 2)) for k, z in res]
    print("light tracing alone, max |z| per bounce:", worst, f"crit {zc:.2f}")
    assert all(m < zc for _, m in worst), (zc, worst)


def test_splat_sum_is_the_per_pixel_sum():
    """``splat_sum`` against float64 np.add.at on random pixels (out-of-range ones dropped), and the same bits for
    the same input (the order of summation is fixed by the sort, not by the device)."""
    r = np.random.default_rng(3)
    n, m = 50, 4000
    pix = r.integers(-5, n + 5, m).astype(np.int32)
    val = r.uniform(0, 1, (m, 3)).astype(np.float32)
    want = np.zeros((n, 3))
    ok = (pix >= 0) & (pix < n)
    np.add.at(want, pix[ok], val[ok].astype(np.float64))
    got = np.asarray(BD.splat_sum(jnp.asarray(pix), jnp.asarray(val), n))
    np.testing.assert_allclose(got, want, rtol=1e-5)  # float32 sums of ~80 terms
    again = np.asarray(jax.jit(BD.splat_sum, static_argnums=2)(jnp.asarray(pix), jnp.asarray(val), n))
    assert np.array_equal(got, again)


def _blocks(mv, n):
    """(mean, one-frame variance) of n x n pixel blocks from per-pixel ones (independent pixels)."""
    m, v = mv
    H, W, C = m.shape
    return (m.reshape(H // n, n, W // n, n, C).mean(axis=(1, 3)),
            v.reshape(H // n, n, W // n, n, C).sum(axis=(1, 3)) / (n * n) ** 2)


def test_T12_strategy_control_wrong_bounce_is_rejected():
    """Power test (must reject): a strategy alone at bounce 1 (s = 1, NEE at x_2) against pt's bounce-0 image,
    with the frames and the test of the per-strategy check.  Without it the per-strategy check could pass by
    rendering one image for every (k, s)."""
    z = _pixel_z(_only_moments("bdpt", 1, 1, STRAT_FRAMES, 311), _only_moments("pt", 0, -1, STRAT_FRAMES, 400),
                 STRAT_FRAMES)
    zc = _z_crit(6 * RES * RES * 3 + 3 * (RES // S0_BLOCK) ** 2 * 3)
    print(f"wrong-bounce control: {100 * np.mean(np.abs(z) > zc):.0f} % of the comparisons beyond {zc:.2f}")
    assert np.mean(np.abs(z) > zc) > 0.25, float(np.mean(np.abs(z) > zc))


@pytest.mark.parametrize("lt", [False, True])
def test_only_bounce_images_sum_to_the_full_image(lt):
    """Same seed and frame: bdpt's ``pt.only_bounce`` = 0 ... b images plus the directly seen emission (the G-buffer's
    L_e, which only_bounce >= 0 drops) sum to the full image, and every selection (only_bounce, ``bdpt.only_s``)
    traces the same rays: they are selects on the same paths.  Tolerance 1e-5 of the image's peak: the sums are
    re-associated in float32."""
    from restirjax.integrators.gbuffer import primary

    cfg, sc, accel = _setup("bdpt", "cornell_1al", MAXB, lt)
    st = render.init_state(cfg, sc)

    def img(**kw):
        _s, L, stats = render.frame(cfg, sc, accel, st, render.make_params(7, cfg, **kw), jnp.uint32(4))
        return np.asarray(L, np.float64), int(stats.rays)
    full, rays = img(pt={"bounces": MAXB})
    parts = [img(pt={"bounces": MAXB, "only_bounce": k}) for k in range(MAXB + 1)]
    strat = [img(pt={"bounces": MAXB, "only_bounce": 1}, bdpt={"only_s": s}) for s in range(4)]
    assert all(r == rays for _, r in parts + strat)
    assert all(p.max() > 0 for p, _ in parts + strat[1:3])  # (s = 0 alone, a rare hit, may be black in one frame)
    # s = 3 at bounce 1 is t = 1: light tracing's splats, black without it
    assert (strat[3][0].max() > 0) == lt
    Le = np.asarray(primary(sc, accel, cfg.screen, jnp.uint32(7), jnp.uint32(4)).Le, np.float64)
    assert Le.max() > 0  # the light is in view: the test sees the s + t = 2 term
    tol = 1e-5 * full.max()
    np.testing.assert_allclose(sum(p for p, _ in parts).reshape(Le.shape) + Le, full.reshape(Le.shape), rtol=0, atol=tol)


# ---------------------------------------------------------------------------------------------------
# T13: determinism; every light type runs


@pytest.mark.parametrize("lt", [False, True])
def test_T13_same_seed_same_bits(lt):
    """Same config, seed and frame: the same bits (with light tracing: the splats included)."""
    cfg, sc, accel = _setup("bdpt", "cornell_1al", MAXB, lt)
    st = render.init_state(cfg, sc)
    p = render.make_params(5, cfg, pt={"bounces": 3}, bdpt={"mis_beta": 2})
    a = render.frame(cfg, sc, accel, st, p, jnp.uint32(9))
    b = render.frame(cfg, sc, accel, st, p, jnp.uint32(9))
    assert np.array_equal(np.asarray(a[1]), np.asarray(b[1]))
    assert jax.tree.all(jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), a[2], b[2]))
    c = render.frame(cfg, sc, accel, st, render.make_params(6, cfg, pt={"bounces": 3}), jnp.uint32(9))
    assert not np.array_equal(np.asarray(a[1]), np.asarray(c[1]))


def test_T4_traced_knobs_never_recompile():
    """pt.bounces (0 ... max_bounces), bdpt.mis_beta, pt.only_bounce, bdpt.only_s, the seed and the frame index are
    traced: one compiled frame."""
    cfg, sc, accel = _setup("bdpt", "cornell_1al")
    st = render.init_state(cfg, sc)
    render.frame(cfg, sc, accel, st, render.make_params(0, cfg, pt={"bounces": 0}), jnp.uint32(0))
    n0 = render.frame._cache_size()
    for i, (b, beta) in enumerate(itertools.product(range(MAXB + 1), (1, 2))):
        render.frame(cfg, sc, accel, st, render.make_params(i, cfg, pt={"bounces": b}, bdpt={"mis_beta": beta}),
                     jnp.uint32(3 + i))
    for k, s in ((0, -1), (1, 0), (2, 3), (-1, 1)):
        render.frame(cfg, sc, accel, st, render.make_params(1, cfg, pt={"bounces": 2, "only_bounce": k},
                                                            bdpt={"only_s": s}), jnp.uint32(1))
    for start, pmax in ((1, 0.95), (3, 0.5)):
        render.frame(cfg, sc, accel, st, render.make_params(2, cfg, pt={"bounces": 3},
                                                            bdpt={"rr": True, "rr_start": start, "rr_pmax": pmax}),
                     jnp.uint32(2))
    assert render.frame._cache_size() == n0


def test_every_light_type_runs_finite_and_counts_rays():
    """A scene with an emissive quad, a point light, the sun and a sky: bdpt renders finite values (every light
    starts light subpaths); rays = N + shadow + bsdf with the light paths' rays in
    bsdf (more than pt's BSDF rays at equal b)."""
    from test_rng import _scene

    out = {}
    for variant in ("bdpt", "pt"):
        cfg = render.RenderConfig(variant=variant, width=RES, height=RES, pt=PTStatic(2))
        sc = render.prepare(_scene(), cfg)
        accel = build_accel(sc)
        kw = {"pt": {"bounces": 2, "rr": False}} if variant == "pt" else {"pt": {"bounces": 2}}
        _st, L, s = render.frame(cfg, sc, accel, render.init_state(cfg, sc), render.make_params(3, cfg, **kw),
                                 jnp.uint32(0))
        assert int(s.nonfinite) == 0 and np.all(np.isfinite(np.asarray(L)))
        out[variant] = int(s.rays) - RES * RES - int(s.shadow_rays)
    assert out["bdpt"] > out["pt"] > 0


# ---------------------------------------------------------------------------------------------------
# Knobs and bad configurations


def test_bdpt_knobs_round_trip():
    c = K.configure("bdpt", {"pt.bounces": 2, "pt.max_bounces": 3, "bdpt.mis_beta": 2}, 8, 8)
    assert c.cfg.variant == "bdpt" and c.cfg.pt.max_bounces == 3 and c.cfg.bdpt == BD.BDPTStatic()
    assert c.effective == {"pt.bounces": 2, "pt.max_bounces": 3, "bdpt.mis_beta": 2, "bdpt.light_tracing": False,
                           "pt.only_bounce": -1, "bdpt.only_s": -1, "bdpt.rr": False, "bdpt.lvc": "off", "bdpt.light_paths": 1.0,
                           "camera_orbit": 0.0}
    assert int(c.params.bdpt.mis_beta) == 2 and int(c.params.pt.bounces) == 2
    assert "bdpt" in render.VARIANTS


@pytest.mark.parametrize("kv,key", [
    ({"bdpt.mis_beta": 3}, "bdpt.mis_beta"), ({"bdpt.mis_beta": 1.5}, "bdpt.mis_beta"),
    ({"bdpt.light_tracing": "yes"}, "bdpt.light_tracing"), ({"bdpt.light_tracing": 1}, "bdpt.light_tracing"),
    ({"pt.bounces": 9}, "pt.bounces"), ({"pt.max_bounces": 2, "pt.bounces": 3}, "pt.bounces"),
    ({"pt.rr": True}, "pt.rr"), ({"sampler": "uniform"}, "sampler"), ({"pt.di_secondary": "ris"}, "pt.di_secondary"),
    ({"bdpt.nope": 1}, "bdpt.nope"), ({"bdpt.only_s": -2}, "bdpt.only_s"), ({"bdpt.light_paths": 0.0}, "bdpt.light_paths"),
    ({"bdpt.light_paths": 1.5}, "bdpt.light_paths"), ({"bdpt.only_s": 67}, "bdpt.only_s"),
    ({"pt.only_bounce": 1.5}, "pt.only_bounce"),
    ({"bdpt.rr": True, "bdpt.rr_pmax": 0.0}, "bdpt.rr_pmax"), ({"bdpt.rr": True, "bdpt.rr_start": 0}, "bdpt.rr_start"),
])
def test_bad_bdpt_config_names_the_key(kv, key):
    with pytest.raises(K.KnobError) as ei:
        K.configure("bdpt", kv, 8, 8)
    assert ei.value.key == key or key in str(ei.value), str(ei.value)


def test_bdpt_roulette_knobs_are_recorded_only_when_used():
    """bdpt.rr_start / rr_pmax are inert at bdpt.rr = false (as pt.rr_start at pt.rr = false): accepted, and left out
    of the row's effective values; with bdpt.rr = true they are recorded."""
    off = K.configure("bdpt", {"bdpt.rr_start": 2}, 8, 8).effective
    assert off["bdpt.rr"] is False and "bdpt.rr_start" not in off and "bdpt.rr_pmax" not in off
    on = K.configure("bdpt", {"bdpt.rr": True, "bdpt.rr_start": 2}, 8, 8).effective
    assert on["bdpt.rr"] is True and on["bdpt.rr_start"] == 2 and on["bdpt.rr_pmax"] == pytest.approx(0.95)


def test_bad_bdpt_objects_name_the_key():
    with pytest.raises(BD.BDPTConfigError, match="bdpt.light_tracing"):
        BD.BDPTStatic(light_tracing="on")
    with pytest.raises(render.ConfigError, match="sampler"):
        render.RenderConfig(variant="bdpt", sampler="uniform")
    with pytest.raises(render.ConfigError, match="bdpt.mis_beta"):
        render.make_params(0, render.RenderConfig(variant="bdpt"), bdpt={"mis_beta": 0})
    with pytest.raises(render.ConfigError, match="bdpt"):
        render.make_params(0, render.RenderConfig(variant="pt"), bdpt={"mis_beta": 2})
    with pytest.raises(render.ConfigError, match="pt.max_bounces"):
        render.RenderConfig(variant="bdpt", pt=PTStatic(di_secondary="ris"))
    with pytest.raises(K.KnobError, match="vanilla does not consume"):
        K.configure("vanilla", {"bdpt.mis_beta": 2}, 8, 8)
