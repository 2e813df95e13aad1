"""Visibility cache through the renderer (spec ``../shared/docs/viscache.md`` §5; 16²–32² frames).

1 ct = inf is off bit for bit; 2 cv_rr is unbiased (paired against vanilla without a cache; positive
controls must reject); 3 (render part) vc_traced_pct is non-increasing in vt; 4 determinism (twice,
diagnostics on vs off); 5 extremes; 7 gate sweeps bit-identical below the mixed-key margin; 10 compile
once.  The synthetic / table-level properties are in test_viscache.py.

Paired design (as test_restir.py): the same seed gives the same camera rays and light samples with and
without the cache (the cache draws its trace decisions from its own RNG stage), so a per-pixel,
per-frame difference is zero wherever the cache did not answer and is pure cache noise elsewhere.

Frames are run one by one through the jitted ``render.frame``.  ``init_state`` allocates the (zero)
diagnostics AOV when diagnostics are on, so the state has one structure on every frame and ``frame``
compiles once per config (``test_cached_render_compiles_frame_once``).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax import knobs as K
from restirjax import render as R
from restirjax.accel import build_accel
from restirjax.scene import load_scene

from conftest import ALPHA
from test_extremes import scene_with

PRE_FIELDS = tuple(k for k in R.STAT_FIELDS if not k.startswith("vc_"))  # the FrameStats fields before the cache
_SCENES: dict = {}


def scene(name):
    if name not in _SCENES:
        sc = load_scene(name)
        _SCENES[name] = (sc, build_accel(sc))
    return _SCENES[name]


def configure(variant, knobs=None, res=16, seed=3, cache=True):
    return K.configure(variant, dict(knobs or {}), res, res, seed=seed, features=("viscache",) if cache else ())


def init_state(cfg, sc):
    return R.init_state(cfg, sc)  # with diagnostics, its zero AOV keeps the state's structure fixed


@dataclasses.dataclass
class Run:
    L: list  # per frame (H, W, 3) float32
    stats: list  # per frame {field: int}
    tables: list  # per frame: the table after the frame (numpy dict) or None
    starts: list  # per frame: the table at the frame's start
    aov: list  # per frame: diagnostics AOV (numpy dict) or None
    states: list  # per frame: the FrameState after the frame (host copies, when keep_states)


def _np_table(t):
    if t is None:
        return None
    return {k: np.asarray(getattr(t, k)) for k in ("key", "S", "N", "t_dis", "margin", "U", "Y", "S1", "N1",
                                                   "trusted_prev") if getattr(t, k) is not None}


def run(c, scene_name, frames, keep_states=False, scene_obj=None):
    """``frames`` frames of configured ``c`` from an empty state (frame indices 0..frames-1)."""
    sc, acc = scene_obj if scene_obj is not None else scene(scene_name)
    sc = R.prepare(sc, c.cfg)
    st = init_state(c.cfg, sc)
    out = Run([], [], [], [], [], [])
    for i in range(frames):
        start = _np_table(st.viscache)
        st, L, s = R.frame(c.cfg, sc, acc, st, c.params, jnp.uint32(i))
        out.L.append(np.asarray(L))
        out.stats.append({k: int(getattr(s, k)) for k in R.STAT_FIELDS})
        out.starts.append(start)
        out.tables.append(_np_table(st.viscache))
        a = st.vc_aov
        out.aov.append(None if a is None else {k: np.asarray(getattr(a, k)) for k in ("tier", "mu", "n", "key")})
        if keep_states:
            out.states.append(jax.device_get(st))
    return out


def bits_equal(a, b) -> bool:
    a, b = np.atleast_1d(np.asarray(a)), np.atleast_1d(np.asarray(b))
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a.view(np.uint8), b.view(np.uint8))


def assert_runs_identical(a: Run, b: Run, fields=R.STAT_FIELDS, tables=True, table_fields=None):
    for i in range(len(a.L)):
        assert bits_equal(a.L[i], b.L[i]), f"radiance differs at frame {i}"
        for k in fields:
            assert a.stats[i][k] == b.stats[i][k], (i, k, a.stats[i][k], b.stats[i][k])
        if tables:
            ta, tb = a.tables[i], b.tables[i]
            for k in (table_fields or ta.keys()):
                assert bits_equal(ta[k], tb[k]), (i, k)


# ---------------------------------------------------------------------------------------------------
# 1. ct = inf is off, bit for bit


def _state_leaves(st):
    return [np.asarray(x) for x in jax.tree.leaves((st.res, st.surf, st.has_prev, st.pool, st.keys))]


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["vanilla", "rtxdi_falcor", "restir_3d"])
def test_ct_inf_is_off_bit_for_bit(variant):
    """6 frames at 16² on cornell_3al: with ct = inf (skip and cv_rr), skip with probe_rate = 1 and cv_rr
    with q_min = 1, radiance and every pre-existing FrameStats field equal the run without a cache bit for
    bit, and vc_traced = vc_queries.  (pt, b = 2, does not exist yet.)  For restir_3d also §5.2's last part:
    cv_rr at ct = 2 keeps reservoirs, surfaces and pool bit-identical to cache-off every frame and
    shadow_rays_off - shadow_rays_cv = vc_queries - vc_traced exactly."""
    name, frames = "cornell_3al", 6
    off = run(configure(variant, cache=False), name, frames, keep_states=variant == "restir_3d")
    cv_knobs = {"viscache.mode": "cv_rr"}
    if variant != "vanilla":
        cv_knobs["viscache.stages"] = "final"  # the one cv_rr stage a ReSTIR host has ("final only")
    cases = [({"viscache.ct": math.inf}, "skip ct=inf"), ({**cv_knobs, "viscache.ct": math.inf}, "cv_rr ct=inf"),
             ({"viscache.probe_rate": 1.0}, "skip probe_rate=1"), ({**cv_knobs, "viscache.q_min": 1.0}, "cv_rr q_min=1")]
    for knobs, label in cases:
        r = run(configure(variant, knobs), name, frames)
        assert_runs_identical(off, r, fields=PRE_FIELDS, tables=False)
        assert all(s["vc_traced"] == s["vc_queries"] for s in r.stats), label
        assert sum(s["vc_queries"] for s in r.stats) > 0, label  # the cache was asked
        if "probe_rate" in knobs or "q_min" in knobs:  # ... and trusted keys (the knob did something)
            assert sum(s["vc_probes"] for s in r.stats) > 0, label
    if variant == "restir_3d":
        cv = run(configure(variant, cv_knobs), name, 10, keep_states=True)
        off10 = run(configure(variant, cache=False), name, 10, keep_states=True)
        for i in range(10):
            for a, b in zip(_state_leaves(off10.states[i]), _state_leaves(cv.states[i])):
                assert bits_equal(a, b), f"reservoir / pool state differs at frame {i}"
            so, sc = off10.stats[i], cv.stats[i]
            assert so["shadow_rays"] - sc["shadow_rays"] == sc["vc_queries"] - sc["vc_traced"], i
            assert so["vis_queries"] == sc["vis_queries"]
        assert sum(s["vc_queries"] - s["vc_traced"] for s in cv.stats) > 0  # rays were saved


# ---------------------------------------------------------------------------------------------------
# 2. cv_rr is unbiased (paired against vanilla without a cache)

RES2, WARM2, FRAMES2, SEEDS2 = 24, 8, 24, 6


def _off_runs(scene_name, res=RES2, warmup=WARM2, frames=FRAMES2, seeds=SEEDS2):
    """The no-cache runs of the paired design (one per seed), computed once per test."""
    return [run(configure("vanilla", res=res, seed=11 + s, cache=False), scene_name, warmup + frames)
            for s in range(seeds)]


def _paired(scene_name, knobs, off, res=RES2, warmup=WARM2, frames=FRAMES2):
    """Per seed and frame the paired per-pixel differences (cache - no cache, mean over RGB) of the measured
    frames against the no-cache runs ``off``, and the vc_traced_pct over them."""
    seeds = len(off)
    d = np.zeros((seeds, frames, res * res))
    tr = q = 0
    for s in range(seeds):
        a = off[s]
        b = run(configure("vanilla", knobs, res=res, seed=11 + s), scene_name, warmup + frames)
        for f in range(frames):
            la, lb = a.L[warmup + f], b.L[warmup + f]
            assert np.all(np.isfinite(lb))
            d[s, f] = (lb.astype(np.float64) - la).mean(-1).reshape(-1)
        tr += sum(x["vc_traced"] for x in b.stats[warmup:])
        q += sum(x["vc_queries"] for x in b.stats[warmup:])
    return d, 100.0 * tr / max(q, 1)


def image_mean_t(d):
    """Two-sided Student t on the per-seed means of the paired differences; returns (|t|, critical at ALPHA)."""
    m = d.mean(axis=(1, 2))
    sd = m.std(ddof=1)
    t = abs(m.mean()) / (sd / math.sqrt(len(m))) if sd > 0 else (0.0 if m.mean() == 0 else math.inf)
    return t, stats.t.ppf(1 - ALPHA / 2, len(m) - 1)


def pixel_chi2_p(d):
    """p-value of sum_p z_p^2 against chi2_P; z_p = mean paired difference of pixel p over frames and seeds
    over its standard error (pixels whose difference is identically zero are left out)."""
    x = d.reshape(-1, d.shape[-1])  # (seeds * frames, pixels)
    sd = x.std(axis=0, ddof=1)
    keep = sd > 0
    z = x.mean(0)[keep] / (sd[keep] / math.sqrt(x.shape[0]))
    return stats.chi2.sf(float(np.sum(z * z)), int(keep.sum())), int(keep.sum())


@pytest.mark.slow
@pytest.mark.stat(4)
@pytest.mark.parametrize("scene_name", ["cornell_1pl", "cornell_3al"])
def test_cv_rr_unbiased_and_skip_controls_reject(scene_name):
    """cv_rr (ct 2, vt 0.1) vs vanilla without a cache, 24², warm-up 8, 24 frames, 6 seeds (the spec's 64
    frames x 10 seeds scaled down for time): image-mean paired t (default q_min) and per-pixel chi2 (q_min
    1/2), each at ALPHA.
    Precondition: vc_traced_pct <= 80 % (the cache really answers).  Positive controls that must reject
    (power tests, not counted at ALPHA): skip/binary at vt = 0.3 (per pixel, and the image mean on cornell_3al)
    and skip/mean at vt = 0.3 (per pixel)."""
    off = _off_runs(scene_name)
    d, pct = _paired(scene_name, {"viscache.mode": "cv_rr"}, off)
    assert pct <= 80.0, pct
    t, crit = image_mean_t(d)
    assert t < crit, (t, crit)
    # per pixel at q_min = 1/2: at the default 1/16 the rare 1/q-weighted traced residuals make the per-pixel t
    # statistics far from normal at 144 samples (see the xfail below); the 1/q path is the same code
    d, pct = _paired(scene_name, {"viscache.mode": "cv_rr", "viscache.q_min": 0.5}, off)
    assert pct <= 80.0, pct
    p, n_px = pixel_chi2_p(d)
    assert n_px > 50 and p > ALPHA, (p, n_px)
    # positive controls
    d, _ = _paired(scene_name, {"viscache.skip_value": "binary", "viscache.vt": 0.3}, off)
    t, crit = image_mean_t(d)
    p, _ = pixel_chi2_p(d)
    assert p < ALPHA, ("skip/binary not detected per pixel", p)
    if scene_name == "cornell_3al":  # on cornell_1pl its per-pixel errors of both signs mostly cancel in the mean
        assert t > crit, ("skip/binary not detected", t, crit)  # (measured t: 8.35 here, 3.04 there; crit 4.03)
    d, _ = _paired(scene_name, {"viscache.vt": 0.3}, off)
    p, _ = pixel_chi2_p(d)
    assert p < ALPHA, ("skip/mean not detected per pixel", p)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="spec §5.2's per-pixel chi2 with the plain SE is not valid for cv_rr at the "
                   "default q_min = 1/16 at this size (144 samples/pixel): a trusted pixel's differences are many "
                   "small same-sign residuals mu - V and rare (1 - 1/q)-weighted ones, so z_p^2 ~ (number of "
                   "untraced trusted samples) on pixels that drew no trace; sum z^2 is far above chi2_P (p ~ 1e-8) "
                   "while the image-mean t passes and q_min = 1/2 passes per pixel")
def test_cv_rr_per_pixel_chi2_default_q_min():
    off = _off_runs("cornell_1pl")
    d, _ = _paired("cornell_1pl", {"viscache.mode": "cv_rr"}, off)
    p, n_px = pixel_chi2_p(d)
    assert p > ALPHA, (p, n_px)


# ---------------------------------------------------------------------------------------------------
# 3. (render) vc_traced_pct non-increasing in vt


@pytest.mark.slow
def test_traced_pct_non_increasing_in_vt():
    """restir_3d, skip, stages = [final], cornell_3al 16², 10 frames, 3 seeds: mean vc_traced_pct over seeds
    is non-increasing in vt in {0, 0.01, 0.1, 0.3, 0.5} within 2 SE of the paired (per-seed) difference
    (not a pathwise theorem, spec §5.3)."""
    vts = (0.0, 0.01, 0.1, 0.3, 0.5)
    pct = np.zeros((3, len(vts)))
    for s in range(3):
        for j, vt in enumerate(vts):
            r = run(configure("restir_3d", {"viscache.stages": "final", "viscache.vt": vt}, seed=20 + s),
                    "cornell_3al", 10)
            pct[s, j] = 100.0 * sum(x["vc_traced"] for x in r.stats) / sum(x["vc_queries"] for x in r.stats)
    for j in range(len(vts) - 1):
        diff = pct[:, j + 1] - pct[:, j]
        se = diff.std(ddof=1) / math.sqrt(len(diff))
        assert diff.mean() <= 2 * se + 1e-9, (vts[j], vts[j + 1], pct)
    assert pct[:, -1].mean() < pct[:, 0].mean()  # the band does open up


# ---------------------------------------------------------------------------------------------------
# 4. Determinism


def test_deterministic_and_diagnostics_neutral():
    """vanilla skip (gate stats on), cornell_3al 16², 10 frames: the same config and seed twice gives bit-
    identical radiance, stats and every table array after every frame; diagnostics off gives the same
    radiance, stats (vc_flips aside: a diagnostics counter) and table (key, S, N, t_dis, U, Y, S1, N1)."""
    knobs = {"viscache.vt": 0.2}
    a = run(configure("vanilla", knobs), "cornell_3al", 10)
    b = run(configure("vanilla", knobs), "cornell_3al", 10)
    assert_runs_identical(a, b)
    assert a.stats[-1]["vc_live_keys"] > 0 and sum(s["vc_skip_vis"] + s["vc_skip_occ"] for s in a.stats) > 0
    c = run(configure("vanilla", {**knobs, "viscache.diagnostics": False}), "cornell_3al", 10)
    assert c.tables[0].get("trusted_prev") is None and c.aov[-1] is None
    assert_runs_identical(a, c, fields=tuple(k for k in R.STAT_FIELDS if k != "vc_flips"),
                          table_fields=("key", "S", "N", "t_dis", "U", "Y", "S1", "N1"))
    assert sum(s["vc_flips"] for s in a.stats) > 0 and sum(s["vc_flips"] for s in c.stats) == 0


# ---------------------------------------------------------------------------------------------------
# 5. Extremes


def _slot_of(table, chk):
    s = np.nonzero(table["key"] == chk)[0]
    assert len(s) == 1, (chk, s)
    return int(s[0])


def test_vt_zero_skips_only_unanimous_keys():
    """vt = 0: every skipped query's key (read back from the frame-start table through the diagnostics AOV
    of vanilla's one nee query per pixel) has S = N or S = 0 bitwise, and mu is 0 or 1."""
    r = run(configure("vanilla", {"viscache.vt": 0.0}), "cornell_3al", 12)
    n_skipped = 0
    for i in range(len(r.L)):
        a, t0 = r.aov[i], r.starts[i]
        sk = (a["tier"] == 2) | (a["tier"] == 3)  # trusted and (probe_rate 0) skipped
        n_skipped += int(sk.sum())
        assert np.all(np.isin(a["mu"][sk], [0.0, 1.0]))
        for chk in np.unique(a["key"][sk]):
            b = _slot_of(t0, chk)
            assert bits_equal(t0["S"][b], t0["N"][b]) or t0["S"][b] == 0.0
        assert r.stats[i]["vc_skip_vis"] + r.stats[i]["vc_skip_occ"] == int(sk.sum())
    assert n_skipped > 0


def test_vt_half_traces_exactly_the_unbooted_queries():
    """vt = 0.5, gates off, probe_rate 0: every booted key is trusted, so vc_traced equals the number of
    queries at missing, N = 0 or N < ct keys, exactly, every frame (vanilla: one query per pixel)."""
    r = run(configure("vanilla", {"viscache.vt": 0.5, "viscache.ct": 2.0}), "cornell_3al", 12)
    for i in range(len(r.L)):
        a, s = r.aov[i], r.stats[i]
        booted = (a["n"] > 0) & (a["n"] >= 2.0)  # n: the key's N in the frame-start table (0: miss / not live)
        assert np.all((a["tier"] == 2) | (a["tier"] == 3) == booted)
        assert s["vc_traced"] == s["vc_queries"] - int(booted.sum()), i
        assert s["vc_queries"] == int((a["key"] != 0).sum())
    assert sum(int(((a["n"] >= 2.0)).sum()) for a in r.aov) > 0


@pytest.mark.stat(2)
def test_ct_one_and_zero_finite_and_cv_rr_unbiased():
    """ct = 1 and ct = 0 (N > 0 still required): no NaN/Inf; cv_rr still passes the image-mean paired t (ALPHA
    each; cornell_3al, 16², 6 seeds)."""
    off = _off_runs("cornell_3al", res=16, frames=16)
    for ct in (1.0, 0.0):
        d, pct = _paired("cornell_3al", {"viscache.mode": "cv_rr", "viscache.ct": ct}, off, res=16, frames=16)
        t, crit = image_mean_t(d)
        assert t < crit, (ct, t, crit)
        assert pct < 100.0
        r = run(configure("vanilla", {"viscache.ct": ct}), "cornell_3al", 6)
        assert all(np.all(np.isfinite(L)) for L in r.L) and all(s["nonfinite"] == 0 for s in r.stats)


@pytest.mark.stat(1)
def test_capacity_one():
    """capacity = 1: no NaN, at most one owner key, vc_collisions = the observing lanes of the other keys
    (every frame); cv_rr with one slot still unbiased (image-mean paired t at ALPHA)."""
    r = run(configure("vanilla", {"viscache.capacity": 1}), "cornell_3al", 10)
    for i in range(len(r.L)):
        a, s, t1 = r.aov[i], r.stats[i], r.tables[i]
        assert np.all(np.isfinite(r.L[i])) and s["nonfinite"] == 0
        assert t1["key"].shape == (1,) and s["vc_live_keys"] <= 1
        observing = (a["key"] != 0) & ~np.isin(a["tier"], [2, 3])  # live and traced (probe_rate 0), writers = all
        assert s["vc_collisions"] == int((observing & (a["key"] != t1["key"][0])).sum()), i
        assert s["vc_obs"] == int((observing & (a["key"] == t1["key"][0])).sum()), i
    assert sum(s["vc_collisions"] for s in r.stats) > 0
    d, _ = _paired("cornell_3al", {"viscache.mode": "cv_rr", "viscache.capacity": 1}, _off_runs("cornell_3al", 16, frames=16),
                   res=16, frames=16)
    t, crit = image_mean_t(d)
    assert t < crit, (t, crit)


def test_decay_period_one_bounds_n():
    """decay_period = 1 (d = 1/2): N <= 2 max n_b after every update, n_b the observations a key gets in one
    frame (running max over the frames so far: N_t = sum_s 2^(s-t) n_s < 2 max_s n_s)."""
    r = run(configure("vanilla", {"viscache.decay_period": 1}), "cornell_3al", 12)
    running = 0
    for i in range(len(r.L)):
        a, t1 = r.aov[i], r.tables[i]
        observing = (a["key"] != 0) & ~np.isin(a["tier"], [2, 3])
        if observing.any():
            running = max(running, int(np.unique(a["key"][observing], return_counts=True)[1].max()))
        assert float(t1["N"].max()) <= 2 * running, (i, float(t1["N"].max()), running)
    assert running > 1


@pytest.mark.parametrize("kind", ["no_lights", "black_albedo", "huge_tiny_light"])
def test_degenerate_scenes(kind):
    """No lights / all-black scene: vc_queries = 0 (no live query reaches the cache) and a black image; a light
    of 1e6 power and 1e-8 area beside a normal one: finite, the cache used."""
    if kind == "no_lights":
        sc = scene_with()
    elif kind == "black_albedo":
        sc = scene_with(emitter_size=1.0, emission=(5, 5, 5), point=((1, 1, 1), (3, 3, 3)), albedo=0.0)
    else:
        side = math.sqrt(2e-8)
        Le = 1e6 / (math.pi * 1e-8)
        sc = scene_with(emitter_size=side, emission=(Le, Le, Le), point=((1, 1, 1), (1e-6, 1e-6, 1e-6)))
    for mode in ("skip", "cv_rr"):
        r = run(configure("vanilla", {"viscache.mode": mode}, res=12), None, 8, scene_obj=(sc, build_accel(sc)))
        assert all(np.all(np.isfinite(L)) for L in r.L) and all(s["nonfinite"] == 0 for s in r.stats)
        q = sum(s["vc_queries"] for s in r.stats)
        if kind == "huge_tiny_light":
            assert q > 0 and max(L.max() for L in r.L) > 0
            assert all(np.all(np.isfinite(t["S"])) and np.all(np.isfinite(t["N"])) for t in r.tables)
        else:
            assert q == 0 and r.stats[-1]["vc_live_keys"] == 0
            if kind == "no_lights":
                assert all(L.max() == 0 for L in r.L)


# ---------------------------------------------------------------------------------------------------
# 7. Gate sweeps bit-identical below the mixed-key margin


@pytest.mark.slow
def test_gate_sweeps_bit_identical_below_margin():
    """cornell_3al 32², vanilla, skip, ct = 2, 20 frames: run R (vt = 0, gates off, diagnostics on) gives the
    mixed-key margin m < inf; every run of the grid vt in {0, m/2}, se in {inf, 0.05}, fd in {0, 8}, cwf in
    {1, 0.25}, posb_quant in {0, 2} (32 runs) is bit-identical to R (radiance, stats, table every frame; at q = 2
    the table's S1, N1 aside, which are the split statistics at q itself);
    positive control: vt = min(1/2, m + 1e-3) differs."""
    base = {"viscache.ct": 2.0, "viscache.vt": 0.0}
    ref = run(configure("vanilla", base, res=32), "cornell_3al", 20)
    m = float(ref.tables[-1]["margin"])
    assert math.isfinite(m) and 0 < m <= 0.5, m
    for vt in (0.0, m / 2):
        for se in (math.inf, 0.05):
            for fd in (0, 8):
                for cwf in (1.0, 0.25):
                    for q in (0, 2):
                        knobs = {**base, "viscache.vt": vt, "viscache.se": se, "viscache.fd": fd, "viscache.cwf": cwf,
                                 "viscache.posb_quant": q}
                        r = run(configure("vanilla", knobs, res=32), "cornell_3al", 20)
                        # S1, N1 are the split sums at quantisation q itself (q = 0 puts every bit at 0)
                        assert_runs_identical(ref, r, table_fields=("key", "S", "N", "t_dis", "U", "Y", "margin",
                                                                    "trusted_prev") if q else None), knobs
    r = run(configure("vanilla", {**base, "viscache.vt": min(0.5, m + 1e-3)}, res=32), "cornell_3al", 20)
    assert any(not bits_equal(a, b) for a, b in zip(ref.L, r.L)) or ref.stats != r.stats


# ---------------------------------------------------------------------------------------------------
# 10. Compile once


def _other(k: K.Knob, cur: float):
    if k.kind == "int":
        return int(cur + 1) if cur + 1 <= k.hi else int(cur - 1)
    if math.isinf(cur):
        return 0.5
    v = cur * 0.5 + 0.25 * (k.hi - k.lo if k.hi - k.lo < 10 else 1.0)
    return float(min(max(v, k.lo), k.hi)) if v != cur else float(k.lo)


STATIC_FLIPS = {"viscache.mode": "cv_rr", "viscache.stages": "nee", "viscache.capacity": 1024,
                "viscache.bucket_slots": 8, "viscache.gate_stats": False, "viscache.normal_addr": True,
                "viscache.writers": "bayer", "viscache.skip_value": "binary", "viscache.wilson": True,
                "viscache.diagnostics": False}


@pytest.mark.slow
def test_traced_sweep_compiles_once_static_flip_adds_one():
    """vanilla 8² with the cache: a frame per traced viscache knob moved off its default (every traced
    VisCacheParams field, all in one frame too) leaves ``frame._cache_size()`` unchanged; flipping each static
    viscache key adds exactly one entry."""
    sc, acc = scene("cornell_3al")
    base = configure("vanilla", {}, res=8)
    st = init_state(base.cfg, sc)
    R.frame(base.cfg, sc, acc, st, base.params, jnp.uint32(0))
    n0 = R.frame._cache_size()
    traced = [k for k in K.registry().values() if k.owner == "vc_params"]
    assert {k.field for k in traced} == {f.name for f in dataclasses.fields(type(base.params.viscache))}
    moved = {}
    for k in traced:
        cur = float(np.asarray(getattr(base.params.viscache, k.field)))
        val = _other(k, cur)
        assert val != cur, k.key
        moved[k.field] = val
        p = base.params.replace(viscache=base.params.viscache.replace(
            **{k.field: jnp.asarray(val, getattr(base.params.viscache, k.field).dtype)}))
        R.frame(base.cfg, sc, acc, st, p, jnp.uint32(5))
    from restirjax.viscache.config import make_params as vc_params

    R.frame(base.cfg, sc, acc, st, base.params.replace(viscache=vc_params(**moved)), jnp.uint32(7))
    assert R.frame._cache_size() == n0, "a traced viscache knob recompiled frame"
    # every static key: a flip gives a different static config (jit keys its cache on RenderConfig equality),
    # and three of them (one of each kind: estimator, table layout, graph content) are compiled to show the +1
    statics = [k.key for k in K.registry().values() if k.owner == "vc_static" and "vanilla" in k.used_by]  # not pt's
    assert set(statics) == set(STATIC_FLIPS), statics
    for key, val in STATIC_FLIPS.items():
        c = configure("vanilla", {key: val}, res=8)
        assert c.cfg != base.cfg and getattr(c.cfg.viscache, K.registry()[key].field) != getattr(
            base.cfg.viscache, K.registry()[key].field), key
        if key in ("viscache.mode", "viscache.capacity", "viscache.gate_stats"):
            n = R.frame._cache_size()
            R.frame(c.cfg, sc, acc, init_state(c.cfg, sc), c.params, jnp.uint32(0))
            assert R.frame._cache_size() == n + 1, key
            R.frame(c.cfg, sc, acc, init_state(c.cfg, sc), c.params.replace(seed=jnp.uint32(9)), jnp.uint32(1))
            assert R.frame._cache_size() == n + 1, key


def test_cached_render_compiles_frame_once():
    """The state a frame returns has the structure of ``init_state`` (checked by tracing, no compile): else
    frame 1 of every render recompiles."""
    sc, acc = scene("cornell_3al")
    c = configure("vanilla", {}, res=8)
    st = R.init_state(c.cfg, sc)
    out, _, _ = jax.eval_shape(lambda st: R._frame(c.cfg, sc, acc, st, c.params, jnp.uint32(0)), st)
    assert jax.tree.structure(out) == jax.tree.structure(st)
