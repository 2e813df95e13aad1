"""ReSTIR PT ``restir_pt`` (restirjax/integrators/restir_pt.py; pathtracing.md §4, §7 T1 / T11 / T13), CPU, fixed seeds.

Statistical tests (each states its false-alarm rate): z- and t-tests are two-sided, Sidak-corrected to the
family-wise rate ``ALPHA`` = 0.01 per test function (tests/conftest.py).  Reuse makes a chain's frames correlated
(temporal history), so a per-frame spread would understate the error of a chain's mean: the reuse tests run S
independent chains (seeds 0 ... S-1, fresh state each) and treat their S mean images as iid (Student t, S - 1
degrees of freedom).  The canonical-only estimator (no reuse) has independent frames and uses the per-frame spread
against ``pt`` (``pt.rr`` off) with another seed.  The positive control (constant 1/M MIS, the labelled biased
switch) is a power test: it must reject (its false failure is a miss, not a false alarm).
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
from restirjax.integrators import restir_pt as RP
from restirjax.integrators.gbuffer import camera_at, primary
from restirjax.pipeline import Counters
from restirjax.scene import load_scene

from conftest import ALPHA
from test_pt import furnace, truth

RES = 8
B = 2  # T11's b


def _sidak_t(m: int, dof: int) -> float:
    return float(stats.t.isf((1.0 - (1.0 - ALPHA) ** (1.0 / m)) / 2.0, dof))


def _sidak_z(m: int) -> float:
    return float(stats.norm.isf((1.0 - (1.0 - ALPHA) ** (1.0 / m)) / 2.0))


@functools.lru_cache(maxsize=None)
def _scene(name: str, variant: str, res: int = RES):
    sc = load_scene(name) if name != "furnace" else furnace(0.5)
    cfg = K.configure(variant, {"pt.max_bounces": B}, res, res, 0).cfg
    sc = render.prepare(sc, cfg)
    return sc, build_accel(sc)


def _chains(name, knobs, seeds, frames, scene=None):
    """(S, H, W, 3) mean images of ``seeds`` independent chains of ``frames`` frames, and the summed counters."""
    c = K.configure("restir_pt", {"pt.max_bounces": B, "pt.bounces": B, **knobs}, RES, RES, 0)
    sc, acc = _scene(name, "restir_pt")
    if scene is not None:
        sc = scene
    out, tot = [], None
    for s in seeds:
        p = render.make_params(s, c.cfg, pt=c.params.pt, rpt=c.params.rpt)
        _st, a1, _a2, t = render.accumulate(c.cfg, sc, acc, render.init_state(c.cfg, sc), p, jnp.uint32(0), frames)
        assert int(t.nonfinite) == 0
        out.append(np.asarray(a1, np.float64) / frames)
        tot = t if tot is None else jax.tree.map(lambda a, b: a + b, tot, t)
    return np.stack(out), tot


@functools.lru_cache(maxsize=None)
def _pt_moments(name: str, frames: int, seed: int = 9999):
    c = K.configure("pt", {"pt.max_bounces": B, "pt.bounces": B, "pt.rr": False}, RES, RES, seed)
    sc, acc = _scene(name, "pt")
    _st, S, S2, tot = render.accumulate(c.cfg, sc, acc, render.init_state(c.cfg, sc), c.params, jnp.uint32(0), frames)
    S, S2 = np.asarray(S, np.float64), np.asarray(S2, np.float64)
    m = S / frames
    return m, np.maximum(S2 / frames - m * m, 0.0) / (frames - 1)  # mean, variance of the mean


def _t_vs_pt(ms, name, pt_frames=4096):
    """Per-pixel t of the chains' mean against pt's (Welch-like: both variances of the mean), and the critical |t|."""
    m_pt, v_pt = _pt_moments(name, pt_frames)
    S = ms.shape[0]
    m, v = ms.mean(0), ms.var(0, ddof=1) / S
    se = np.sqrt(v + v_pt)
    t = np.where(se > 0, (m - m_pt) / np.where(se > 0, se, 1.0), 0.0)
    return t, _sidak_t(t.size, S - 1)


# ---------------------------------------------------------------------------------------------------
# T11: shifts -- identity, round trip, Jacobian inverse


@pytest.mark.parametrize("name", ["cornell_3al", "cornell_glossy"])
@pytest.mark.parametrize("shift", RP.SHIFTS)
def test_T11_identity_and_round_trip(name, shift):
    """A sample shifted onto its own primary hit keeps F and J = 1; shifted onto another primary hit (the next
    frame's jitter) and back, it returns to F and J J^-1 = 1 (1e-3, the spec's bound) on every lane where the forward
    shift succeeded.  F's tolerance: 2e-3 on Lambertian paths (float rounding of the re-derived vertices); 1e-2 with
    the GGX floor, because the canonical path's BSDF weight uses the sampled direction and a shift the direction
    between the vertices, which differ by ~eps / t rad (the ray's offset origin) and a GGX alpha = 0.1 lobe turns
    that into ~1e-3 relative (measured 1.2e-3 at 24^2)."""
    res = 12
    c = K.configure("restir_pt", {"pt.bounces": 3, "pt.max_bounces": 3, "restir_pt.shift": shift}, res, res, 0)
    sc = render.prepare(load_scene(name), c.cfg)
    acc = build_accel(sc)
    st, rp, seed = c.cfg.rpt, c.params.rpt, c.params.seed

    @jax.jit
    def run(sc, acc):
        cam = camera_at(sc, 0, 0.0)
        g0 = primary(sc, acc, c.cfg.screen, seed, jnp.uint32(0), cam)
        g1 = primary(sc, acc, c.cfg.screen, seed, jnp.uint32(1), cam)
        _di, r, _c, _s = RP.canonical(sc, acc, g0, "power", st, rp, jnp.int32(3), 3, seed, jnp.uint32(0))
        _y, F_id, J_id, _c1 = RP.shift(sc, acc, g0, r, "power", st, rp, 3, seed)
        y, _F, J, _c2 = RP.shift(sc, acc, g1, r, "power", st, rp, 3, seed)
        _yb, F_back, J_back, _c3 = RP.shift(sc, acc, g0, y, "power", st, rp, 3, seed)
        return r, F_id, J_id, y, J, F_back, J_back

    r, F_id, J_id, y, J, F_back, J_back = jax.device_get(run(sc, acc))
    v = np.asarray(r.valid)
    assert v.sum() > res * res // 2
    F0 = np.asarray(r.F)
    scale = np.abs(F0).max(-1) + 1e-30
    tol = 1e-2 if name == "cornell_glossy" else 2e-3
    assert np.all((np.abs(F_id - F0).max(-1) / scale)[v] <= tol)
    assert np.all(np.abs(J_id[v] - 1.0) <= 1e-3)
    ok = v & np.asarray(y.valid)
    assert ok.sum() > v.sum() // 2  # most shifts onto the jittered primary hit succeed
    assert np.all((np.abs(F_back - F0).max(-1) / scale)[ok] <= tol)
    assert np.all(np.abs(J[ok] * J_back[ok] - 1.0) <= 1e-3)
    if shift == "replay":
        assert np.all(J[ok] == 1.0)
    k = np.asarray(r.k_rc)[v]
    if shift == "reconnection":
        assert np.all(k == 2)
    if shift == "replay":
        assert np.all(k == 0)
    if shift == "hybrid" and name == "cornell_glossy":  # the GGX floor makes some paths reconnect later or never
        assert np.any(k == 0) and np.any(k > 2)


@pytest.mark.slow  # ~80 s on 2 cores: two compiles
def test_T11_hybrid_with_nothing_rough_is_replay():
    """rc_roughness > 1 and rc_spec_max < 0: no vertex is rough, so hybrid has no rc vertex and shifts by pure replay:
    every frame's counters (rays, shifts, failures: every decision) equal shift = replay's exactly, and its image to
    float rounding, 1e-6 relative (the spec asks bit for bit; the two programs differ by the hybrid's rule checks,
    which XLA fuses differently, so FMA contraction changes last bits: measured <= 7e-9 relative, on <= 6 of 192
    values per frame)."""
    sc, acc = _scene("cornell_glossy", "restir_pt")
    out = []
    for knobs in ({"restir_pt.shift": "hybrid", "restir_pt.rc_roughness": 2.0, "restir_pt.rc_spec_max": -1.0},
                  {"restir_pt.shift": "replay"}):
        c = K.configure("restir_pt", {"pt.max_bounces": B, "pt.bounces": B, **knobs}, RES, RES, 3)
        state, frames = render.init_state(c.cfg, sc), []
        for i in range(5):  # each frame's image and counters (frame 0 has no history: its reuse is spatial only)
            state, L, st = render.frame(c.cfg, sc, acc, state, c.params, jnp.uint32(i))
            frames.append((np.asarray(L), int(st.rays), int(st.shadow_rays), int(st.rpt_shifts), int(st.rpt_shift_fails),
                           int(st.rpt_rc_shifts)))
        out.append(frames)
    for fa, fb in zip(*out):
        assert fa[1:] == fb[1:]
        assert np.abs(fa[0] - fb[0]).max() <= 1e-6 * np.abs(fb[0]).max()
    assert sum(f[3] for f in out[0]) > 0
    assert sum(int(f[5]) for f in out[0]) == 0  # nothing rough: no shift reconnects


def test_T11_all_shifts_fail_is_canonical_only(monkeypatch):
    """Every shift failing (``shift`` replaced by one that returns F' = 0, |J| = 0 for every lane) makes temporal +
    spatial reuse (talbot temporal, pairwise spatial) return the canonical sample with its own weight: each frame's
    image equals reuse-off's at the same seed to 1e-6 relative (the spec asks bit for bit; W goes through
    m_c p̂ W / p̂ with m_c = (1 + K) / (K + 1), which rounds in the last bits), while the shifts were attempted."""
    sc, acc = _scene("cornell_glossy", "restir_pt")

    def failing(scene, accel, y1, r, *args):
        n = y1.hit.shape[0]
        base_ok = jnp.sum(r.valid & y1.hit).astype(jnp.int32)
        z = jnp.zeros((n,), jnp.float32)
        out = r.replace(F=jnp.zeros((n, 3), jnp.float32), p_hat=z, len=jnp.zeros((n,), jnp.uint8))
        return out, jnp.zeros((n, 3), jnp.float32), z, Counters.zeros().set(rpt_shifts=base_ok, rpt_shift_fails=base_ok)

    out = []
    try:
        for knobs, patch in (({}, True), ({"restir_pt.temporal": False, "restir_pt.spatial": False}, False)):
            jax.clear_caches()  # render.frame is jitted per static config: trace it afresh with / without the patch
            if patch:
                monkeypatch.setattr(RP, "shift", failing)
            else:
                monkeypatch.undo()
            c = K.configure("restir_pt", {"pt.max_bounces": B, "pt.bounces": B, **knobs}, RES, RES, 4)
            state, frames = render.init_state(c.cfg, sc), []
            for i in range(4):
                state, L, st = render.frame(c.cfg, sc, acc, state, c.params, jnp.uint32(i))
                frames.append((np.asarray(L), int(st.rpt_shifts), int(st.rpt_shift_fails)))
            out.append(frames)
    finally:
        monkeypatch.undo()
        jax.clear_caches()  # no other test may reuse the patched trace
    for (La, sh, fails), (Lb, sh0, _f0) in zip(*out):
        assert sh == fails and sh0 == 0
        assert np.abs(La - Lb).max() <= 1e-6 * np.abs(Lb).max()
    assert all(f[1] > 0 for f in out[0][1:])  # frames >= 1 shift the temporal and spatial samples


# ---------------------------------------------------------------------------------------------------
# Unbiasedness: canonical only vs pt; reuse vs pt and vs the furnace's truth (T1)


@pytest.mark.stat(1)
def test_canonical_only_equals_pt_per_pixel():
    """Reuse off: DI(x_1) + F(Y) W over the 2b candidates has pt's expectation per pixel (cornell_3al, b = 2, 8192
    frames each, independent seeds; Sidak over 192 channel-pixels at ALPHA)."""
    c = K.configure("restir_pt", {"pt.max_bounces": B, "pt.bounces": B, "restir_pt.temporal": False,
                                  "restir_pt.spatial": False}, RES, RES, 7)
    sc, acc = _scene("cornell_3al", "restir_pt")
    n = 8192
    _st, S, S2, tot = render.accumulate(c.cfg, sc, acc, render.init_state(c.cfg, sc), c.params, jnp.uint32(0), n)
    S, S2 = np.asarray(S, np.float64), np.asarray(S2, np.float64)
    m = S / n
    v = np.maximum(S2 / n - m * m, 0.0) / (n - 1)
    m_pt, v_pt = _pt_moments("cornell_3al", n)
    z = (m - m_pt) / np.sqrt(v + v_pt)
    assert int(tot.rpt_shifts) == 0
    assert np.abs(z).max() < _sidak_z(z.size), np.abs(z).max()


@pytest.mark.stat(1)
def test_T1_furnace_with_reuse():
    """T1 with reuse on (hybrid, temporal + pairwise spatial): the closed cube's image mean equals
    L_e (1 - rho^{b+2}) / (1 - rho) (rho = 0.5, b = 2: 1.875); 12 chains of 24 frames, t-test on the chains' means
    at ALPHA (11 dof)."""
    ms, tot = _chains("furnace", {}, range(12), 24)
    means = ms[..., 0].mean(axis=(1, 2))
    t = (means.mean() - truth(0.5, B)) / (means.std(ddof=1) / np.sqrt(len(means)))
    assert abs(t) < stats.t.isf(ALPHA / 2, len(means) - 1), (means.mean(), t)
    assert int(tot.rpt_shifts) > 0 and int(tot.rpt_shift_fails) < int(tot.rpt_shifts)
    assert abs(means.mean() / truth(0.5, B) - 1.0) < 0.02  # and close: the cube's estimator has little variance


REUSE = {"temporal": {"restir_pt.spatial": False}, "spatial": {"restir_pt.temporal": False}, "both": {},
         "none": {"restir_pt.temporal": False, "restir_pt.spatial": False}}


def _reuse_vs_pt(name, which, knobs=None, seeds=24, frames=32):
    ms, tot = _chains(name, {**REUSE[which], **(knobs or {})}, range(seeds), frames)
    t, crit = _t_vs_pt(ms, name)
    return np.abs(t).max(), crit, tot


@pytest.mark.stat(1)
def test_T11_reuse_unbiased_cornell_3al_both():
    """Temporal + spatial reuse (hybrid, talbot / pairwise) vs pt per pixel (cornell_3al, b = 2): 24 chains x 32
    frames against 4096 pt frames, Sidak over 192 channel-pixels at ALPHA (t, 23 dof)."""
    tmax, crit, tot = _reuse_vs_pt("cornell_3al", "both")
    assert tmax < crit, (tmax, crit)
    assert int(tot.rpt_shifts) > 0


@pytest.mark.stat(1)
@pytest.mark.slow
@pytest.mark.parametrize("name,which,knobs", [
    ("cornell_3al", "temporal", None), ("cornell_3al", "spatial", None),
    ("cornell_glossy", "temporal", None), ("cornell_glossy", "spatial", None), ("cornell_glossy", "both", None),
    ("cornell_3al", "both", {"restir_pt.shift": "reconnection"}), ("cornell_glossy", "both", {"restir_pt.shift": "replay"}),
    ("cornell_glossy", "spatial", {"restir_pt.neighbour_source": "cell", "restir_pt.k_world": 6}),
    ("cornell_3al", "both", {"restir_pt.spatial_mis": "talbot"}), ("cornell_3al", "both", {"restir_pt.temporal_mis": "pairwise"}),
    ("cornell_3al", "temporal", {"restir_pt.m_cap": 1.0}), ("cornell_3al", "temporal", {"restir_pt.m_cap": 1e6}),
])
def test_T11_reuse_unbiased_slow(name, which, knobs):
    """As the test above for the other passes, scenes, shifts, MIS kinds and the m_cap extremes."""
    tmax, crit, _tot = _reuse_vs_pt(name, which, knobs)
    assert tmax < crit, (tmax, crit)


@pytest.mark.stat(1)
def test_T11_reuse_unbiased_world_space_neighbours():
    """Spatial reuse with world-space neighbours (``neighbour_source = cell``, k_world 4, pairwise) vs pt, as above
    (cornell_3al, b = 2, 24 chains x 32 frames, Sidak over 192 channel-pixels at ALPHA)."""
    tmax, crit, tot = _reuse_vs_pt("cornell_3al", "spatial", {"restir_pt.neighbour_source": "cell"})
    assert tmax < crit, (tmax, crit)
    assert int(tot.rpt_shifts) > 0


def test_cell_neighbours_share_the_jittered_cell():
    """World-space neighbours are other pixels whose primary hit lies within the jittered cell (centre distance
    <= 1.5 cell diagonals) with the same normal octant; some pixels find one; the same seed and frame give the same
    neighbours (16^2 cornell_3al, cells of 4 px)."""
    c = K.configure("restir_pt", {"pt.max_bounces": B, "restir_pt.neighbour_source": "cell", "restir_pt.cell_px": 4.0},
                    16, 16, 0)
    sc, acc = _scene("cornell_3al", "restir_pt")
    cam = camera_at(sc, 0, 0.0)
    g = primary(sc, acc, c.cfg.screen, jnp.uint32(0), jnp.uint32(0), cam)
    rp = c.params.rpt
    q, act = RP.cell_neighbours(c.cfg, sc, cam, g, rp, jnp.uint32(0), jnp.uint32(0), 6)
    q2, act2 = RP.cell_neighbours(c.cfg, sc, cam, g, rp, jnp.uint32(0), jnp.uint32(0), 6)
    assert np.array_equal(np.asarray(q), np.asarray(q2)) and np.array_equal(np.asarray(act), np.asarray(act2))
    q, act = np.asarray(q), np.asarray(act)
    x, nrm, depth = np.asarray(g.x), np.asarray(g.n), np.asarray(g.depth)
    pix = np.broadcast_to(np.arange(q.shape[1]), q.shape)
    assert act.sum() > 0 and not np.any(act[4:])  # k_world = 4 of the 6 slots
    assert not np.any(act & (q == pix))
    size = 4.0 * 2.0 * depth * float(cam.tan_half_fov) / 16 * np.sqrt(2.0)  # the level rounds to within sqrt(2)
    d = np.linalg.norm(x[q] - x[None], axis=-1)
    assert np.all(d[act] <= (1.5 * np.sqrt(3.0) * np.broadcast_to(size, q.shape))[act])
    assert np.all(((nrm[q] >= 0) == (nrm[None] >= 0)).all(-1)[act])  # the key's normal-octant tag


SUFFIX = {"restir_pt.suffix_reuse": True, "restir_pt.k_suffix": 8}


@pytest.mark.stat(1)
def test_T11_suffix_reuse_unbiased_cornell_3al_both():
    """Conditional suffix reuse at x_2 (k_suffix 8, pairwise) beside temporal + spatial path reuse vs pt per pixel
    (cornell_3al, b = 2: the suffix reservoirs hold the length-4 paths), as the reuse tests above: 24 chains x 32
    frames against 4096 pt frames, Sidak over 192 channel-pixels at ALPHA (t, 23 dof)."""
    tmax, crit, tot = _reuse_vs_pt("cornell_3al", "both", SUFFIX)
    assert tmax < crit, (tmax, crit)
    assert int(tot.rpt_shifts) > 0


@pytest.mark.stat(1)
@pytest.mark.slow
@pytest.mark.parametrize("name,which,knobs", [
    ("cornell_glossy", "both", SUFFIX), ("cornell_3al", "none", {**SUFFIX, "restir_pt.k_suffix": 1}),
    ("cornell_glossy", "none", {**SUFFIX, "restir_pt.suffix_cell_px": 64.0}),
])
def test_T11_suffix_reuse_unbiased_slow(name, which, knobs):
    """As the test above on cornell_glossy, without path reuse, with one neighbour and with large cells."""
    tmax, crit, _tot = _reuse_vs_pt(name, which, knobs)
    assert tmax < crit, (tmax, crit)


def _gris_weight_without_mis(m, p_hat_c, W, J):
    return p_hat_c * W * J  # every technique weighted 1: the weights sum to K + 1, not one


@pytest.mark.stat(1)
def test_T11_suffix_reuse_without_mis_is_biased_positive_control(monkeypatch):
    """The suffix gather with every MIS weight replaced by 1 (``gris.resampling_weight`` patched; temporal and
    spatial reuse off, so only the gather calls it) must be rejected by the same per-pixel test (a power test:
    rejecting is the expected outcome), on the same chains as an unpatched run that must pass."""
    try:
        jax.clear_caches()
        monkeypatch.setattr(RP.gris, "resampling_weight", _gris_weight_without_mis)
        tmax, crit, _tot = _reuse_vs_pt("cornell_3al", "none", SUFFIX)
    finally:
        monkeypatch.undo()
        jax.clear_caches()  # no other test may reuse the patched trace
    assert tmax > crit, (tmax, crit)
    tmax, crit, _tot = _reuse_vs_pt("cornell_3al", "none", SUFFIX)
    assert tmax < crit, (tmax, crit)


def test_T11_all_suffix_shifts_fail_is_own_suffix(monkeypatch):
    """Every suffix shift failing (``suffix_shift`` replaced by one that returns F' = 0, |J| = 0) makes the gather
    return the pixel's own suffix sample with its own weight: the image equals DI + F W of the length-3 reservoir +
    F W of the own suffix reservoir from ``canonical`` (reuse of paths off), to 1e-6 relative (m_c = (1 + K)/(K + 1)
    rounds in the last bits)."""
    sc, acc = _scene("cornell_glossy", "restir_pt")

    def failing(scene, accel, y2, beta2, r):
        n = y2.hit.shape[0]
        base_ok = jnp.sum(r.valid & y2.hit).astype(jnp.int32)
        z = jnp.zeros((n,), jnp.float32)
        out = r.replace(F=jnp.zeros((n, 3), jnp.float32), p_hat=z, len=jnp.zeros((n,), jnp.uint8))
        return out, jnp.zeros((n, 3), jnp.float32), z, Counters.zeros().set(rpt_shifts=base_ok, rpt_shift_fails=base_ok)

    c = K.configure("restir_pt", {"pt.max_bounces": B, "pt.bounces": B, **REUSE["none"], **SUFFIX}, RES, RES, 4)
    try:
        jax.clear_caches()
        monkeypatch.setattr(RP, "suffix_shift", failing)
        state = render.init_state(c.cfg, sc)
        _state, L, st = render.frame(c.cfg, sc, acc, state, c.params, jnp.uint32(0))
    finally:
        monkeypatch.undo()
        jax.clear_caches()
    cam = camera_at(sc, 0, 0.0)
    g = primary(sc, acc, c.cfg.screen, c.params.seed, jnp.uint32(0), cam)
    DI, r, _c, (r_s, _y2, _b2) = RP.canonical(sc, acc, g, c.cfg.sampler, c.cfg.rpt, c.params.rpt, jnp.int32(B), B,
                                              c.params.seed, jnp.uint32(0))
    want = DI + jnp.where(g.hit[:, None], r.F * r.W[:, None] + r_s.F * r_s.W[:, None], 0.0)
    want = np.asarray(want).reshape(np.asarray(L).shape)
    assert int(st.rpt_shifts) > 0 and int(st.rpt_shifts) == int(st.rpt_shift_fails)
    assert np.abs(np.asarray(L) - want).max() <= 1e-6 * np.abs(want).max()
    assert np.abs(np.asarray(r_s.F * r_s.W[:, None])).max() > 0  # the own suffixes carry light


def test_T11_constant_mis_is_biased_positive_control():
    """Constant 1/M MIS (the labelled biased switch) must be rejected by the same per-pixel test (a power test:
    rejecting is the expected outcome; it ignores that a neighbour's shift cannot produce every path)."""
    tmax, crit, _tot = _reuse_vs_pt("cornell_3al", "both", {"restir_pt.spatial_mis": "constant",
                                                            "restir_pt.temporal_mis": "constant"})
    assert tmax > crit, (tmax, crit)


# ---------------------------------------------------------------------------------------------------
# T13 determinism, counters, T4 no recompiles, bad config


@pytest.mark.slow  # ~80 s on 2 cores: two compiles
def test_T13_same_seed_same_bits_and_ray_identity():
    sc, acc = _scene("cornell_glossy", "restir_pt")
    c = K.configure("restir_pt", {"pt.max_bounces": B, "pt.bounces": B}, RES, RES, 5)
    runs = [render.accumulate(c.cfg, sc, acc, render.init_state(c.cfg, sc), c.params, jnp.uint32(0), 4)
            for _ in range(2)]
    assert np.array_equal(np.asarray(runs[0][1]), np.asarray(runs[1][1]))
    t = runs[0][3]
    assert int(t.rays) - 4 * RES * RES - int(t.shadow_rays) > 0  # the BSDF rays: canonical paths and replays
    assert 0 < int(t.shadow_rays) <= int(t.vis_queries)
    assert 0 < int(t.rpt_shift_fails) <= int(t.rpt_shifts)
    assert 0 < int(t.rpt_rc_shifts) <= int(t.rpt_shifts)  # cornell_glossy's diffuse walls reconnect


def test_T4_traced_knobs_never_recompile():
    sc, acc = _scene("cornell_3al", "restir_pt")
    c = K.configure("restir_pt", {"pt.max_bounces": B}, RES, RES, 0)
    state = render.init_state(c.cfg, sc)
    render.frame(c.cfg, sc, acc, state, c.params, jnp.uint32(0))
    n0 = render.frame._cache_size()
    for kv in ({"pt.bounces": 1}, {"restir_pt.neighbours": 1, "restir_pt.radius": 5.0},
               {"restir_pt.m_cap": 1e6, "restir_pt.rc_roughness": 2.0, "restir_pt.rc_distance": 0.1}):
        c2 = K.configure("restir_pt", {"pt.max_bounces": B, **kv}, RES, RES, 1)
        assert c2.cfg == c.cfg
        render.frame(c.cfg, sc, acc, state, c2.params, jnp.uint32(1))
    assert render.frame._cache_size() == n0


@pytest.mark.parametrize("kv,key", [
    ({"restir_pt.shift": "teleport"}, "restir_pt.shift"),
    ({"restir_pt.neighbour_source": "sphere"}, "restir_pt.neighbour_source"),
    ({"restir_pt.neighbour_source": "cell", "restir_pt.k_world": 9}, "restir_pt.k_world"),
    ({"restir_pt.suffix_reuse": 1}, "restir_pt.suffix_reuse"),
    ({"restir_pt.suffix_reuse": True, "restir_pt.k_suffix": 9}, "restir_pt.k_suffix"),
    ({"restir_pt.suffix_reuse": True, "restir_pt.suffix_cell_px": 0.0}, "restir_pt.suffix_cell_px"),
    ({"restir_pt.neighbours": 9}, "restir_pt.neighbours"),
    ({"restir_pt.m_cap": 0.5}, "restir_pt.m_cap"),
    ({"restir_pt.rc_spec_max": 2.0}, "restir_pt.rc_spec_max"),
    ({"sampler": "light_bvh"}, "sampler"),
    ({"pt.rr": False}, "pt.rr"),
])
def test_bad_restir_pt_config_names_the_key(kv, key):
    with pytest.raises(K.KnobError) as ei:
        K.configure("restir_pt", kv, 8, 8)
    assert ei.value.key == key or key in str(ei.value), str(ei.value)


def test_restir_pt_knobs_round_trip_and_inert_switch_knobs():
    c = K.configure("restir_pt", {"restir_pt.shift": "replay", "restir_pt.neighbours": 2, "pt.bounces": 3}, 8, 8)
    assert c.effective["restir_pt.shift"] == "replay" and c.effective["restir_pt.neighbours"] == 2
    assert c.effective["pt.bounces"] == 3
    assert "restir_pt.rc_roughness" not in c.effective  # consumed only by the hybrid shift
    with pytest.raises(K.KnobError, match="restir_pt.spatial=true"):
        K.configure("restir_pt", {"restir_pt.spatial": False, "restir_pt.radius": 5.0}, 8, 8)
    with pytest.raises(K.KnobError, match="neighbour_source=cell"):  # k_world is inert with screen neighbours
        K.configure("restir_pt", {"restir_pt.k_world": 2}, 8, 8)
    with pytest.raises(K.KnobError, match="suffix_reuse=true"):  # k_suffix is inert without suffix reuse
        K.configure("restir_pt", {"restir_pt.k_suffix": 2}, 8, 8)
    with pytest.raises(K.KnobError, match="vanilla does not consume"):
        K.configure("vanilla", {"restir_pt.shift": "replay"}, 8, 8)
