"""T10: the per-cell radiance control variate of ``pt`` (``pt.cv.mode``; pathtracing.md §3.4, §7 T10).

1. ``pt.cv.q_min = 1`` reproduces the no-CV image bit for bit (q = 1: every path goes on, the CV term is
   alpha g (1 - 1) = 0), every counter too, while the cells still learn.
2. ``rad`` is unbiased against no CV, paired (the same seeds: a surviving path draws the random numbers it draws
   without the CV, so the per-pixel difference is the CV's noise only), with the cells a frozen snapshot: the
   warm cells, and adversarial ones (every mean times 10, every mean times 1e-6 ~ 0; m2 = 0 so q = q_min at
   every trusted cell: the CV ends many paths with a wrong mean).  Positive control, which must reject:
   ``biased_terminate`` with the 10x cells.
3. ``cv.update`` does not depend on lane order (permuted records give the same cells bit for bit) and merges as
   the two-pass formulas on the host.
4. Sweeping every traced ``pt.cv.*`` knob compiles nothing new.
5. Extremes: a 1-bucket table, m_cap 1 and b = 8 with every cache on (pool, visibility cache, CV) stay finite.
6. Bad config names the key.
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp
import pytest

from restirjax import knobs as K
from restirjax import render as R
from restirjax.integrators import cv as cvm

from conftest import ALPHA
from test_viscache_render import bits_equal, image_mean_t, pixel_chi2_p, scene

PT = {"pt.max_bounces": 2, "pt.bounces": 2, "pt.rr": False}


def configure(knobs, res=16, seed=3, features=()):
    return K.configure("pt", dict(knobs), res, res, seed=seed, features=features)


def frames(c, n, scene_name="cornell_3al", state=None, frozen=False, start=0):
    """n frames; returns (images (n, H, W, 3), per-frame stats dicts, per-bounce tables, the last state).
    ``frozen``: every frame starts from ``state`` (the cells are a fixed snapshot)."""
    sc, acc = scene(scene_name)
    sc = R.prepare(sc, c.cfg)
    st0 = state if state is not None else R.init_state(c.cfg, sc)
    st, L, S, P = st0, [], [], []
    for i in range(n):
        st, img, s = R.frame(c.cfg, sc, acc, st0 if frozen else st, c.params, jnp.uint32(start + i))
        L.append(np.asarray(img))
        S.append({k: int(getattr(s, k)) for k in R.STAT_FIELDS})
        P.append(np.asarray(s.pt_vertex))
    return np.asarray(L), S, P, st


def test_q_min_one_is_no_cv_bit_for_bit():
    """cornell_3al 16², b = 2, 6 frames: rad with q_min 1 equals pt without the CV (radiance, FrameStats, the
    per-bounce table), and its cells hold keys after the frames."""
    a = frames(configure(PT), 6)
    b = frames(configure({**PT, "pt.cv.mode": "rad", "pt.cv.q_min": 1.0, "pt.cv.n_min": 1}), 6)
    assert bits_equal(a[0], b[0])
    cvf = ("cv_records", "cv_drops")  # the cells' own counters: 0 without the CV
    assert [{k: v for k, v in s.items() if k not in cvf} for s in a[1]] == \
        [{k: v for k, v in s.items() if k not in cvf} for s in b[1]]
    assert all(s["cv_records"] == 0 for s in a[1]) and sum(s["cv_records"] for s in b[1]) > 0
    assert all(0 <= s["cv_drops"] <= s["cv_records"] for s in b[1])
    assert all(np.array_equal(x, y) for x, y in zip(a[2], b[2]))
    assert int(np.sum(np.asarray(b[3].cv.key) != 0)) > 0
    assert float(np.max(np.asarray(b[3].cv.n))) >= 2


def test_traced_cv_knobs_do_not_recompile():
    """8², rad: frames with every traced pt.cv.* knob moved leave ``frame._cache_size()`` unchanged."""
    c = configure({**PT, "pt.cv.mode": "rad"}, res=8)
    sc, acc = scene("cornell_3al")
    sc = R.prepare(sc, c.cfg)
    st = R.init_state(c.cfg, sc)
    st, _, _ = R.frame(c.cfg, sc, acc, st, c.params, jnp.uint32(0))
    n0 = R.frame._cache_size()
    pt = c.params.pt
    for field, val in (("cv_start", 3), ("cv_alpha", 0.5), ("cv_kappa", 4.0), ("cv_q_min", 0.25), ("cv_n_min", 2),
                       ("cv_m_cap", 8), ("cv_footprint_px", 2.0)):
        p = c.params.replace(pt=pt.replace(**{field: jnp.asarray(val, getattr(pt, field).dtype)}))
        st, _, _ = R.frame(c.cfg, sc, acc, st, p, jnp.uint32(1))
    assert R.frame._cache_size() == n0


def test_update_is_order_free_and_merges_exactly():
    """3,000 random records into 64 buckets (some keys new, some colliding), twice: the second batch permuted.
    Cells equal bit for bit; n, mean and m2 match a float64 host merge to 1e-4 relative (float32 sums)."""
    rng = np.random.default_rng(5)
    C, M = 64, 3000
    cells = cvm.empty(C)
    bucket = rng.integers(0, C, M).astype(np.int32)
    check = (bucket.astype(np.uint32) * 7 + 1 + (rng.random(M) < 0.05)).astype(np.uint32)  # 5 %: a rival key
    valid = rng.random(M) < 0.8
    R_ = rng.gamma(0.5, 2.0, (M, 3)).astype(np.float32)
    pix = np.arange(M, dtype=np.int32)
    c1, d1 = cvm.update(cells, jnp.asarray(bucket), jnp.asarray(check), jnp.asarray(valid), jnp.asarray(R_),
                        jnp.asarray(pix), 1 << 20)
    perm = rng.permutation(M)
    c2, d2 = cvm.update(cells, jnp.asarray(bucket[perm]), jnp.asarray(check[perm]), jnp.asarray(valid[perm]),
                        jnp.asarray(R_[perm]), jnp.asarray(pix[perm]), 1 << 20)
    for f in ("key", "n", "mean", "m2"):
        assert bits_equal(getattr(c1, f), getattr(c2, f)), f
    assert int(d1) == int(d2)
    key = np.asarray(c1.key)
    lum = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731 - sampling.luminance
    for b in range(C):
        sel = valid & (bucket == b) & (check == key[b])
        n = int(sel.sum())
        assert float(c1.n[b]) == n
        if n:
            x = R_[sel].astype(np.float64)
            np.testing.assert_allclose(np.asarray(c1.mean[b]), x.mean(0), rtol=1e-4)
            np.testing.assert_allclose(float(c1.m2[b]), np.sum((lum(x) - lum(x.mean(0))) ** 2), rtol=1e-4, atol=1e-5)
    # a second merge into the same cells: Chan's formula against the host merge of both batches
    c3, _ = cvm.update(c1, jnp.asarray(bucket), jnp.asarray(check), jnp.asarray(valid), jnp.asarray(R_ * 2),
                       jnp.asarray(pix), 1 << 20)
    b = int(np.argmax(np.asarray(c1.n)))
    sel = valid & (bucket == b) & (check == key[b])
    x = np.concatenate([R_[sel], 2 * R_[sel]]).astype(np.float64)
    np.testing.assert_allclose(np.asarray(c3.mean[b]), x.mean(0), rtol=1e-4)
    np.testing.assert_allclose(float(c3.m2[b]), np.sum((lum(x) - lum(x.mean(0))) ** 2), rtol=1e-4)
    c4, _ = cvm.update(c1, jnp.asarray(bucket), jnp.asarray(check), jnp.asarray(valid), jnp.asarray(R_),
                       jnp.asarray(pix), 4)  # m_cap 4: counts saturate, the mean is kept
    assert float(np.max(np.asarray(c4.n))) == 4.0


RES, WARM, FRAMES, SEEDS = 16, 16, 16, 6
CV = {**PT, "pt.cv.mode": "rad", "pt.cv.n_min": 4, "pt.cv.kappa": 0.5}


def _adversarial(st, scale):
    """The cells of ``st`` with every mean times ``scale`` and m2 = 0 (q = q_min at every trusted cell)."""
    c = st.cv
    return st.replace(cv=c.replace(mean=c.mean * scale, m2=jnp.zeros_like(c.m2)))


@pytest.mark.slow
@pytest.mark.stat(8)
def test_rad_unbiased_with_warm_and_adversarial_cells_and_biased_control_rejects():
    """cornell_3al 16², b = 2, RR off; per seed (6): 16 warm-up frames fill the cells, then 16 frames from a frozen
    snapshot of them against pt without the CV, paired by seed and frame.  Cases: the warm cells (kappa 0.5), and
    adversarial cells (every mean x10, or x1e-6 ~ 0; m2 = 0, so q = q_min at every trusted cell) at q_min 0.0625
    and 0.5.  The image-mean t test runs on every case; the per-pixel chi-square test on the warm and q_min 0.5
    cases.  At q_min 0.0625 the residual (B/q - 1) R̂ is so skewed that per-pixel z is not normal at this sample
    size: for plain roulette (alpha 0, x10 cells) sum z² over 256 pixels fell 469 -> 354 -> 314 at 16 / 64 / 256
    frames while the relative bias fell 0.7 % -> 0.02 % -> 0.007 % (a sampling artefact, not bias), so there the
    t test on per-seed means (thousands of samples each) carries it.  8 statistical tests at ALPHA: false-alarm
    rate about 8 ALPHA.  Preconditions: the CV ended >= 5 % of the lanes reaching x_2.  Positive control, which
    must reject (image t and per-pixel chi-square): biased_terminate with the x10 cells."""
    off = [frames(configure(PT, res=RES, seed=40 + s), FRAMES, start=WARM)[0] for s in range(SEEDS)]
    warm = [frames(configure(CV, res=RES, seed=40 + s), WARM)[3] for s in range(SEEDS)]

    def paired(knobs, make_state):
        d = np.zeros((SEEDS, FRAMES, RES * RES))
        skips = reach = 0
        for s in range(SEEDS):
            L, _S, P, _ = frames(configure(knobs, res=RES, seed=40 + s), FRAMES, state=make_state(warm[s]),
                                 frozen=True, start=WARM)
            assert np.all(np.isfinite(L))
            d[s] = (L.astype(np.float64) - off[s]).mean(-1).reshape(FRAMES, -1)
            skips += sum(int(p[-1, 1]) for p in P)
            reach += sum(int(p[-1, 1] + p[0, 1]) for p in P)
        return d, skips / max(reach, 1)

    cases = [(CV, 1.0, True)] + [({**CV, "pt.cv.q_min": qm}, k, qm >= 0.5) for qm in (0.0625, 0.5) for k in (10.0, 1e-6)]
    for knobs, scale, per_pixel in cases:
        d, frac = paired(knobs, (lambda st: st) if scale == 1.0 else (lambda st, k=scale: _adversarial(st, k)))
        assert frac >= 0.05, (knobs, scale, frac)
        t, crit = image_mean_t(d)
        assert t < crit, (knobs, scale, t, crit)
        if per_pixel:
            p, _n = pixel_chi2_p(d)
            assert p > ALPHA, (knobs, scale, p)
    db, frac = paired({**PT, "pt.cv.mode": "biased_terminate", "pt.cv.n_min": 4}, lambda st: _adversarial(st, 10.0))
    assert frac >= 0.05, frac
    t, crit = image_mean_t(db)
    p, _n = pixel_chi2_p(db)
    assert t > crit and p < ALPHA, (t, crit, p)


@pytest.mark.slow
def test_extremes_stay_finite():
    """cornell_3al 8²: a 1-bucket CV table with m_cap 1 and n_min 1 (b = 2), and b = 8 with every cache on (the pool
    at every vertex, the visibility cache readwrite with cv_rr, the CV), 8 frames each: no NaN or Inf, and the
    1-bucket table holds at most one key."""
    a = frames(configure({**PT, "pt.cv.mode": "rad", "pt.cv.cells": 1, "pt.cv.m_cap": 1, "pt.cv.n_min": 1,
                          "pt.cv.q_min": 1e-6}, res=8), 8)
    assert np.all(np.isfinite(a[0])) and all(s["nonfinite"] == 0 for s in a[1])
    assert int(np.sum(np.asarray(a[3].cv.key) != 0)) <= 1
    b = frames(configure({"pt.max_bounces": 8, "pt.bounces": 8, "pt.di_secondary": "pool", "pt.pool_write_depth": 0,
                          "pt.cv.mode": "rad", "pt.cv.n_min": 1, "viscache.mode": "cv_rr",
                          "pt.vis_secondary": "readwrite"}, res=8, features=("viscache",)), 8)
    assert np.all(np.isfinite(b[0])) and all(s["nonfinite"] == 0 for s in b[1])


def test_bad_cv_config_names_the_key():
    with pytest.raises(K.KnobError, match="pt.cv.cells"):
        configure({**PT, "pt.cv.mode": "rad", "pt.cv.cells": 3})
    with pytest.raises(K.KnobError, match="pt.cv.mode"):
        configure({**PT, "pt.cv.mode": "sometimes"})
    with pytest.raises(K.KnobError, match="pt.cv.alpha.*pt.cv.mode=rad"):
        configure({**PT, "pt.cv.alpha": 0.5})
    with pytest.raises(K.KnobError, match="pt.cv.kappa"):
        configure({**PT, "pt.cv.mode": "biased_terminate", "pt.cv.kappa": 1.0})
