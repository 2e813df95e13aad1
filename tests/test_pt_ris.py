"""``pt.di_secondary = ris`` (pathtracing.md §1.2, §3.1's fresh K-RIS without reuse): unbiasedness, b = 0 =
vanilla, no recompiles over ``pt.n_local_secondary``, and the rays it saves.

* T1's closed-cube furnace with ``pt.di_mis = proxy`` reproduces L_e (1 - rho^{b+2}) / (1 - rho).  (With
  ``di_mis = none`` the furnace is not a usable test: light sampling alone at a point next to an emitting wall
  has a second moment ~ 1/delta^2 in the distance delta to the edge, so the pixel estimator has infinite
  variance and its sample means run low.  MIS with the BSDF ray bounds it; that is what ``proxy`` is for.)
* ``di_mis = none`` against ``pt`` with vanilla DI at every vertex on cornell_1al (finite variance there:
  the light sits in the ceiling, away from every other emitter-adjacent surface): per-pixel Welch z-test.
* b = 0 gives vanilla's image bit for bit (no secondary vertex runs).

Statistical tests (fixed seeds; Sidak-corrected to ``ALPHA`` of tests/conftest.py per test): the furnace
cases as one family; the per-pixel, per-channel comparison as one family.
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
from restirjax.integrators.pt import VERTEX_FIELDS, PTStatic
from restirjax.pipeline import FrameState
from restirjax.scene import load_scene

import test_pt as tp
from conftest import ALPHA


@functools.lru_cache(maxsize=None)
def _furnace_ris():
    cfg = render.RenderConfig(variant="pt", sampler="power", width=tp.RES, height=tp.RES,
                              pt=PTStatic(4, di_secondary="ris", di_mis="proxy"))
    sc = render.prepare(tp.furnace(), cfg)
    return cfg, sc, build_accel(sc)


FURNACE = [(0.5, 1, 1, False), (0.5, 4, 4, True), (0.9, 1, 4, False), (0.9, 4, 1, True), (0.9, 4, 8, False),
           (1.0, 4, 4, True)]


@pytest.mark.stat(1)
def test_ris_proxy_furnace_is_analytic():
    """rho x b x K (candidates) x RR (from x_2, pmax 0.95): the image mean of 256 frames against the analytic
    answer, |z| below the Sidak bound of the 6 cases; the lanes alive at x_{k+1} equal N for k <= b without RR
    (the path is that of vanilla DI: RIS changes only what x_j's NEE adds); no recompile across K."""
    cfg, sc, accel = _furnace_ris()
    zc = tp._z_crit(len(FURNACE))
    n0 = None
    for i, (rho, b, k, rr) in enumerate(FURNACE):
        p = render.make_params(3000 + i, cfg, pt={"bounces": b, "n_local_secondary": k, "rr": rr, "rr_start": 2})
        (m, _lo, _hi, nf), tot = tp.frame_means(cfg, tp.with_albedo(sc, rho), accel, p, jnp.uint32(0))
        n0 = n0 or tp.frame_means._cache_size()
        assert int(np.sum(nf)) == 0
        m = np.asarray(m, np.float64)
        z = (m.mean() - tp.truth(rho, b)) / (m.std(ddof=1) / np.sqrt(len(m)))
        assert abs(z) < zc, ((rho, b, k, rr), m.mean(), tp.truth(rho, b), z)
        alive = np.asarray(tot.pt_vertex)[VERTEX_FIELDS.index("alive")]
        if not rr:
            assert np.all(alive[:b + 1] == tp.FRAMES * tp.N_PX), alive
    assert tp.frame_means._cache_size() == n0


RES = 8
FRAMES = 512


def _moments(cfg, sc, accel, seed, b, **pt):
    p = render.make_params(seed, cfg, pt={"bounces": b, **pt})
    _, s1, s2, tot = render.accumulate(cfg, sc, accel, FrameState(), p, jnp.uint32(0), FRAMES)
    m = np.asarray(s1, np.float64) / FRAMES
    var = np.maximum(np.asarray(s2, np.float64) / FRAMES - m * m, 0.0) * FRAMES / (FRAMES - 1)
    return m, var / FRAMES, jax.device_get(tot)


@pytest.mark.slow  # ~45 s CPU: two compiles and 2 x 512 frames
@pytest.mark.stat(1)
def test_ris_none_matches_vanilla_di_and_saves_the_last_bsdf_ray():
    """cornell_1al, 8 x 8, b = 2, 512 frames each, independent seeds: ris (K = 4, di_mis none) vs vanilla DI at every
    vertex, per pixel and channel |z| below the Sidak bound over the 192 comparisons.  ris traces no BSDF ray at
    x_{b+1} (nothing left to collect); the paths' first b bounces are the same process (same alive fractions
    within the binomial spread: not asserted, printed by the failure message only).  b = 0: bit for bit
    vanilla's image."""
    scene = load_scene("cornell_1al")
    out = {}
    for name, pts in (("ris", PTStatic(2, di_secondary="ris")), ("vanilla", PTStatic(2))):
        cfg = render.RenderConfig(variant="pt", sampler="power", width=RES, height=RES, pt=pts)
        sc = render.prepare(scene, cfg)
        accel = build_accel(sc)
        out[name] = _moments(cfg, sc, accel, 11 if name == "ris" else 12, 2, n_local_secondary=4, rr_start=2)
        p0 = render.make_params(1, cfg, pt={"bounces": 0})
        out[name + "_b0"] = np.asarray(render.frame(cfg, sc, accel, FrameState(), p0, jnp.uint32(5))[1])
    (mr, vr, tr), (mv, vv, tv) = out["ris"], out["vanilla"]
    z = (mr - mv) / np.sqrt(vr + vv + 1e-30)
    m = z.size
    zc = float(stats.norm.isf((1.0 - (1.0 - ALPHA) ** (1.0 / m)) / 2.0))
    assert np.max(np.abs(z)) < zc, (float(np.max(np.abs(z))), zc, float(mr.mean()), float(mv.mean()))
    bsdf = VERTEX_FIELDS.index("bsdf_rays")
    pr, pv = np.asarray(tr.pt_vertex), np.asarray(tv.pt_vertex)
    assert pr[bsdf, 2] == 0 and pv[bsdf, 2] > 0, (pr[bsdf], pv[bsdf])
    assert int(tr.rays) < int(tv.rays)
    assert np.array_equal(out["ris_b0"], out["vanilla_b0"])


def test_ris_knobs():
    """Knob read-back; n_local_secondary is traced (no recompile from 1 to its capacity) and bounded by the static
    pt.max_local_secondary (the error names both keys)."""
    c = K.configure("pt", {"pt.di_secondary": "ris", "pt.di_mis": "proxy", "pt.n_local_secondary": 3}, 8, 8)
    assert c.cfg.pt == PTStatic(8, di_secondary="ris", di_mis="proxy")
    e = c.effective
    assert (e["pt.di_secondary"], e["pt.di_mis"], e["pt.n_local_secondary"], e["pt.max_local_secondary"]) == \
        ("ris", "proxy", 3, 8)
    with pytest.raises(K.KnobError, match=r"^pt.n_local_secondary=9 is not allowed: .*pt.max_local_secondary=8"):
        K.configure("pt", {"pt.di_secondary": "ris", "pt.n_local_secondary": 9}, 8, 8)
    with pytest.raises(K.KnobError, match=r"^pt.di_secondary='bogus' is not allowed"):
        K.configure("pt", {"pt.di_secondary": "bogus"}, 8, 8)
    assert K.configure("pt", {"pt.di_secondary": "ris", "pt.max_local_secondary": 2}, 8,
                       8).effective["pt.n_local_secondary"] == 2
    with pytest.raises(K.KnobError, match=r"^pt.n_local_secondary=3 is not allowed: pt consumes it only with "
                                          r"pt.di_secondary=ris"):
        K.configure("pt", {"pt.n_local_secondary": 3}, 8, 8)  # inert with vanilla DI: refused when set directly
    cfg = render.RenderConfig(variant="pt", width=6, height=6, pt=PTStatic(2, di_secondary="ris", max_local_secondary=8))
    sc = render.prepare(load_scene("cornell_1al"), cfg)
    accel = build_accel(sc)
    imgs = []
    for k in range(1, 9):
        p = render.make_params(0, cfg, pt={"bounces": 2, "n_local_secondary": k})
        imgs.append(np.asarray(render.frame(cfg, sc, accel, FrameState(), p, jnp.uint32(0))[1]).tobytes())
        if k == 1:
            n0 = render.frame._cache_size()
    assert render.frame._cache_size() == n0 and len(set(imgs)) == 8
