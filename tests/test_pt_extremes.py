"""T6 (pathtracing.md §7): the path tracer at its extremes.  The sampler's extreme uniforms u in {0, 1 - 2^-24}
are tested on the lobe itself (tests/test_pt_ggx.py); here whole frames:

* the closed furnace at rho = 1, b = 8 with RR off, RR on with rr_pmax = 1 and with 0.95: the analytic mean
  b + 2, every frame finite, each pixel below its per-sample bound, and (pmax 0.95) the lanes alive at x_{k+1}
  following the roulette's binomial law;
* an open scene at b = 8: every lane has escaped or died after two vertices, the loop stops there and the image
  and counters equal b = 1's bit for bit;
* a 1e-6-area light of 1e6 power, and the same scene with its emission x 1e6 (the image scales exactly), and
  grazing camera rays along the floor: finite.

Statistical tests: the furnace, 3 mean z-tests and 7 binomial z-tests of the alive counts, Sidak-corrected to
``ALPHA`` (tests/conftest.py) as one family; fixed seeds.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import render
from restirjax.accel import build_accel
from restirjax.integrators.pt import VERTEX_FIELDS, PTStatic
from restirjax.pipeline import FrameState
from restirjax.scene.scene import CameraSpec, Material, make_scene

import test_pt as tp


@pytest.mark.stat(1)
def test_T6_closed_furnace_rho1_b8():
    """rho = 1, b = 8 (10 = b + 2 bounces of unit light): RR off; RR on from x_2 with rr_pmax 1 (P = min(1, beta w)
    = 1 up to rounding: nothing dies); with rr_pmax 0.95 (P = 0.95 at every rouletted vertex since beta >= 1).
    Per sample, D_j <= 1/2 (power heuristic: p_b p_l / (p_b^2 + p_l^2)) and E_{j+1} <= 1/P_j, so a pixel is at
    most 1 + sum_j beta_j (1/2 + 1/P_j) with beta_j = 0.95^-(j - 2)+ (the spec's beta <= 0.95^-(b + 2 - rr_start)
    at the last term)."""
    b, n = 8, tp.FRAMES * tp.N_PX
    cfg, sc, accel = tp._furnace_setup("power")
    sc1 = tp.with_albedo(sc, 1.0)
    cases = (("rr_off", False, 1.0), ("rr_pmax_1", True, 1.0), ("rr_pmax_0.95", True, 0.95))
    zc = tp._z_crit(len(cases) + (b - 1))
    for i, (name, rr, pmax) in enumerate(cases):
        p = render.make_params(2000 + i, cfg, pt={"bounces": b, "rr": rr, "rr_start": 2, "rr_pmax": pmax})
        (m, lo, hi, nf), tot = tp.frame_means(cfg, sc1, accel, p, jnp.uint32(0))
        assert int(np.sum(nf)) == 0, name
        m = np.asarray(m, np.float64)
        z = (m.mean() - (b + 2)) / (m.std(ddof=1) / math.sqrt(len(m)))
        assert abs(z) < zc, (name, m.mean(), z)
        P = pmax if rr else 1.0
        beta = [P ** -max(0, j - 2) for j in range(1, b + 2)]
        bound = 1.0 + sum(bj * (0.5 + (1.0 / P if j >= 2 else 1.0)) for j, bj in zip(range(1, b + 2), beta))
        # 1e-4 relative: float32 rounding of the per-sample sums (each term is within a few ulps of its bound)
        assert float(np.max(hi)) <= bound * (1 + 1e-4) and float(np.min(lo)) >= 1.0 - 1e-6, (name, float(np.max(hi)), bound)
        alive = np.asarray(tot.pt_vertex, np.int64)[VERTEX_FIELDS.index("alive")]
        if pmax == 1.0:
            assert np.all(alive == n), (name, alive)  # nothing is rouletted away at P = 1
        else:
            for k in range(2, b + 1):  # x_{k+1} needs k - 1 survivals (continuations from x_2 ... x_k)
                q = 0.95 ** (k - 1)
                zk = (alive[k] - n * q) / math.sqrt(n * q * (1 - q))
                assert abs(zk) < zc, (k, alive[k], n * q, zk)


def test_T6_open_scene_b8_stops_early():
    """tests/test_pt's floor + one-sided black emitter + env map: a path leaves x_1 (floor) towards the sky or the
    emitter (albedo 0), so nothing lives at x_3.  b = 8 must stop there: image, scalar counters and the
    per-bounce table equal b = 1's bit for bit, the table is 0 from k = 2 on, and no value is non-finite."""
    cfg = render.RenderConfig(variant="pt", sampler="power", width=10, height=10, pt=PTStatic(8))
    sc = render.prepare(tp._env_scene(), cfg)
    accel = build_accel(sc)
    out = []
    for b in (1, 8):
        _, L, s = render.frame(cfg, sc, accel, FrameState(), render.make_params(4, cfg, pt={"bounces": b}),
                               jnp.uint32(3))
        out.append((np.asarray(L), jax.device_get(s)))
    (L1, s1), (L8, s8) = out
    assert np.array_equal(L1, L8) and np.all(np.isfinite(L8)) and int(s8.nonfinite) == 0
    assert all(int(getattr(s1, k)) == int(getattr(s8, k)) for k in render.STAT_FIELDS)
    pv = np.asarray(s8.pt_vertex)
    assert np.array_equal(np.asarray(s1.pt_vertex), pv)
    assert pv[VERTEX_FIELDS.index("alive"), 1] > 0 and not np.any(pv[:, 2:])


def _tiny_light_scene(camera):
    """A 20 m grey floor under a 1 mm x 1 mm (1e-6 m^2) one-sided light of radiance 1e12 (power pi 1e6) 3 m up."""
    h = 5e-4
    verts = [(-10, 0, -10), (-10, 0, 10), (10, 0, 10), (10, 0, -10), (-h, 3, -h), (h, 3, -h), (h, 3, h), (-h, 3, h)]
    faces = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
    v = np.array(verts, float)
    f = np.array([t if np.cross(v[t[1]] - v[t[0]], v[t[2]] - v[t[0]])[1] * (1 if i < 2 else -1) > 0 else
                  [t[0], t[2], t[1]] for i, t in enumerate(faces)])  # floor faces up, the light down
    mats = [Material(albedo=(0.5, 0.5, 0.5)), Material(albedo=(0.0, 0.0, 0.0), emission=(1e12, 1e12, 1e12))]
    return make_scene(v, f, np.array([0, 0, 1, 1]), mats, camera, name="pt_tiny_light")


def test_T6_tiny_huge_light_and_grazing_rays():
    """b = 2, 8 x 8: finite and lit; x 1e6 more emission (a scene replace: the same compiled frame) gives 1e6 x the
    image (relative 1e-4: float32 rounding of the scaled products); a camera 1 mm above the floor looking along it
    (grazing hits, cos ~ 1e-4) gives a finite image."""
    cfg = render.RenderConfig(variant="pt", sampler="power", width=8, height=8, pt=PTStatic(2))
    cams = {"above": CameraSpec(origin=(0, 5, -5), target=(0, 0, 0)),
            "grazing": CameraSpec(origin=(0, 1e-3, -9.5), target=(0, 0, 9.5))}
    for name, cam in cams.items():
        sc = render.prepare(_tiny_light_scene(cam), cfg)
        accel = build_accel(sc)
        p = render.make_params(1, cfg, pt={"bounces": 2, "rr_start": 2})
        _, L, s = render.frame(cfg, sc, accel, FrameState(), p, jnp.uint32(0))
        L = np.asarray(L, np.float64)
        assert int(s.nonfinite) == 0 and np.all(np.isfinite(L)) and np.all(L >= 0) and L.mean() > 0, name
        if name == "above":
            k = 1e6
            big = sc.replace(mat_emission=sc.mat_emission * k, light_radiance=sc.light_radiance * k,
                             light_power=sc.light_power * k)
            n0 = render.frame._cache_size()
            _, Lb, sb = render.frame(cfg, big, accel, FrameState(), p, jnp.uint32(0))
            assert render.frame._cache_size() == n0 and int(sb.nonfinite) == 0
            np.testing.assert_allclose(np.asarray(Lb, np.float64), k * L, rtol=1e-4, atol=0)
