"""ReSTIR DI: reservoir primitives, unbiasedness of the bias-correction modes, numerical extremes.

Unbiasedness is tested against ``vanilla`` (itself tested against analytic irradiance in
test_vanilla.py) with a *paired* design: for each of S seeds both estimators render the same camera
rays (same CAMERA stream), so pixel-jitter noise cancels in the per-seed difference of image means;
a two-sided Student-t test on the S differences, false-alarm rate ``ALPHA`` (tests/conftest.py) per
test, fixed seeds.
The boiling filter is off in these tests: it trades bias for less boiling by design.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.pipeline import Screen
from restirjax.render import RenderConfig, make_params, render
from restirjax.restir import reservoir as rs
from restirjax.restir.config import PRESETS
from restirjax.scene import load_scene
from restirjax.scene.scene import CameraSpec, Material, make_scene

from conftest import ALPHA

RES = 24
SEEDS = 10
WARMUP, FRAMES = 6, 6
BASE = dataclasses.replace(PRESETS["rtxdi_library"][0], presampled_tiles=False, local_sampler="power",
                           max_local=8, max_spatial_samples=4)


# ---------------------------------------------------------------------------------------------------
# Reservoir primitives


@pytest.mark.stat(1)
def test_stream_selects_proportionally_to_weights():
    """1e6 vmapped trials of streaming 5 candidates: selection frequencies match w / sum w (chi2)."""
    w = jnp.array([0.5, 2.0, 0.0, 1.0, 6.5])
    n = 1_000_000
    u = jax.random.uniform(jax.random.key(0), (5, n))
    r = rs.empty(n)
    for i in range(5):
        r = rs.stream(r, jnp.full((n,), i, jnp.int32), jnp.zeros((n, 2)), jnp.full((n,), w[i]), jnp.ones(n), u[i])
    counts = np.bincount(np.asarray(r.light), minlength=5)
    exp = np.asarray(w / w.sum()) * n
    assert counts[2] == 0  # zero weight is never selected (strict '<')
    keep = exp > 0
    p = stats.chi2.sf(((counts[keep] - exp[keep]) ** 2 / exp[keep]).sum(), keep.sum() - 1)
    assert p > ALPHA
    np.testing.assert_allclose(np.asarray(r.w_sum), float(w.sum()), rtol=1e-6)
    assert np.all(np.asarray(r.M) == 5)


@pytest.mark.stat(3)
def test_combine_is_order_independent_in_distribution():
    n = 400_000
    key = jax.random.key(1)
    mk = lambda light, W, M: rs.empty(n).replace(light=jnp.full((n,), light, jnp.int32), W=jnp.full((n,), W),  # noqa: E731
                                                 M=jnp.full((n,), M), p_hat=jnp.ones(n))
    a, b, c = mk(0, 1.0, 3.0), mk(1, 2.0, 1.0), mk(2, 0.5, 4.0)
    u = jax.random.uniform(key, (6, n))

    def chain(order, uu):
        r = rs.empty(n)
        for k, q in enumerate(order):
            r = rs.combine(r, q, jnp.ones(n), uu[k])
        return np.bincount(np.asarray(r.light), minlength=3)

    c1, c2 = chain([a, b, c], u[:3]), chain([c, a, b], u[3:])
    exp = np.array([3.0, 2.0, 2.0]) / 7.0 * n  # weights p_hat * W * M
    for cnt in (c1, c2):
        assert stats.chi2.sf(((cnt - exp) ** 2 / exp).sum(), 2) > ALPHA
    table = np.stack([c1, c2])
    assert stats.chi2_contingency(table)[1] > ALPHA


def test_finalize_zero_denominator_and_sanitize():
    r = rs.empty(4).replace(light=jnp.array([0, 1, 2, 3]), w_sum=jnp.array([1.0, 1.0, 0.0, 5.0]),
                            p_hat=jnp.array([0.0, 2.0, 1.0, 1.0]), M=jnp.ones(4))
    f = rs.finalize(r, 1.0, jnp.array([1.0, 0.0, 1.0, 2.0]))
    np.testing.assert_array_equal(np.asarray(f.W), [0.0, 0.0, 0.0, 2.5])
    np.testing.assert_array_equal(np.asarray(f.light), [-1, -1, -1, 3])
    bad = f.replace(W=jnp.array([jnp.nan, jnp.inf, -1.0, 2.0]))
    s = rs.sanitize(bad)
    np.testing.assert_array_equal(np.asarray(s.light), [-1, -1, -1, 3])
    assert np.all(np.isfinite(np.asarray(s.W)))


# ---------------------------------------------------------------------------------------------------
# Unbiasedness (paired against vanilla)


def _vanilla_means(scene, orbit):
    cfg = RenderConfig(variant="vanilla", sampler="power", width=RES, height=RES)
    return np.array([render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False,
                            params=make_params(s + 1, cfg, camera_orbit=orbit)).image.mean(dtype=np.float64)
                     for s in range(SEEDS)])


def _restir_means(scene, st, orbit, **knobs):
    cfg = RenderConfig(variant="rtxdi_library", width=RES, height=RES, restir=st)
    knobs = {"boiling_strength": 0.0, "n_local": 8, **knobs}
    out = []
    for s in range(SEEDS):
        r = render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False,
                   params=make_params(s + 1, cfg, camera_orbit=orbit, **knobs))
        assert r.stats["nonfinite"] == 0
        out.append(r.image.mean(dtype=np.float64))
    return np.array(out)


def paired_t(d):
    t = d.mean() / (d.std(ddof=1) / np.sqrt(len(d)))
    return abs(t), stats.t.ppf(1 - ALPHA / 2, len(d) - 1)


CASES = [  # (scene, temporal mode, spatial mode, candidate visibility)
    ("cornell_1al", "raytraced", "raytraced", True),
    ("cornell_3al", "basic", "basic", False),
    ("cornell_32pl", "basic", "pairwise", False),
]


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("orbit", [0.0, 1.0], ids=["static", "moving"])
@pytest.mark.parametrize("scene_name,bt,bs,cv", CASES)
def test_unbiased_against_vanilla(scene_name, bt, bs, cv, orbit):
    scene = load_scene(scene_name)
    st = dataclasses.replace(BASE, bias_temporal=bt, bias_spatial=bs, candidate_visibility=cv)
    d = _restir_means(scene, st, orbit) - _vanilla_means(scene, orbit)
    t, t_crit = paired_t(d)
    assert t < t_crit, (d.mean(), d.std(ddof=1), t, t_crit)


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("orbit", [0.0, 1.0], ids=["static", "moving"])
@pytest.mark.parametrize("scene_name", ["cornell_1al", "cornell_3al", "cornell_32pl"])
@pytest.mark.parametrize("mode", ["basic", "pairwise", "raytraced"])
def test_unbiased_full_matrix(mode, scene_name, orbit):
    st = dataclasses.replace(BASE, bias_temporal="basic" if mode == "pairwise" else mode, bias_spatial=mode,
                             candidate_visibility=mode == "raytraced")
    scene = load_scene(scene_name)
    d = _restir_means(scene, st, orbit) - _vanilla_means(scene, orbit)
    t, t_crit = paired_t(d)
    assert t < t_crit, (d.mean(), t, t_crit)


@pytest.mark.slow
@pytest.mark.stat(1)
def test_presampled_tiles_unbiased():
    """rtxdi_falcor's presampled power tiles (pdf mipmap) with ray-traced correction."""
    scene = load_scene("cornell_3al")
    st = dataclasses.replace(PRESETS["rtxdi_falcor"][0], bias_temporal="raytraced", bias_spatial="raytraced",
                             tile_count=16, tile_size=64, max_spatial_samples=2, max_spatial_iterations=2)
    d = _restir_means(scene, st, 0.0, n_local=8, spatial_iterations=2) - _vanilla_means(scene, 0.0)
    t, t_crit = paired_t(d)
    assert t < t_crit, (d.mean(), t, t_crit)


# ---------------------------------------------------------------------------------------------------
# Extremes: one static config, many traced knob values (no recompiles)


@pytest.mark.slow
@pytest.mark.parametrize("knobs", [
    dict(m_cap=1.0), dict(m_cap=1e6), dict(n_local=1), dict(n_local=8), dict(spatial_radius=0.0),
    dict(spatial_radius=1e4), dict(spatial_samples=4, disocclusion_boost=4), dict(boiling_strength=1.0),
], ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()))
def test_extreme_knobs_finite(knobs):
    scene = load_scene("cornell_3al")
    st = dataclasses.replace(BASE, bias_temporal="raytraced", bias_spatial="raytraced")
    cfg = RenderConfig(variant="rtxdi_library", width=16, height=16, restir=st)
    r = render(scene, cfg, 3, seed=3, warmup=3, timing=False, params=make_params(3, cfg, **knobs))
    assert r.stats["nonfinite"] == 0 and np.all(np.isfinite(r.image)) and r.image.max() > 0


def _box(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [3, 7, 6], [3, 6, 2], [0, 4, 7], [0, 7, 3],
         [1, 2, 6], [1, 6, 5]]
    return v, f


@pytest.mark.slow
def test_every_candidate_occluded_and_extreme_powers():
    """Lights sealed inside a closed box (all candidates occluded) plus one 1e6 light among 1e-6 ones."""
    verts, faces, fmat = [[-10, 0, -10], [-10, 0, 10], [10, 0, 10], [10, 0, -10]], [[0, 1, 2], [0, 2, 3]], [0, 0]
    bv, bf = _box((-1, 0.1, -1), (1, 2, 1))
    faces += [[a + len(verts) for a in t] for t in bf]
    verts += bv
    fmat += [0] * len(bf)
    pls = [((0.0, 1.0, 0.0), (1e6, 1e6, 1e6))] + [((0.1 * i, 1.0, 0.1), (1e-6, 1e-6, 1e-6)) for i in range(5)]
    scene = make_scene(np.array(verts, float), np.array(faces), np.array(fmat), [Material()],
                       CameraSpec(origin=(0, 5, -8), target=(0, 0, 0)), point_lights=pls)
    st = dataclasses.replace(BASE, bias_temporal="raytraced", bias_spatial="raytraced")
    cfg = RenderConfig(variant="rtxdi_library", width=16, height=16, restir=st)
    r = render(scene, cfg, 3, seed=1, warmup=3, timing=False, params=make_params(1, cfg))
    assert r.stats["nonfinite"] == 0
    assert np.all(r.image == 0)  # every light is sealed in: nothing reaches the camera
    assert r.stats["shadow_rays"] > 0


@pytest.mark.slow
def test_off_mode_bias_is_measured():
    """Bias correction 'off' (1/M) under reuse with a moving camera is biased; the paired test sees it.

    This also shows the unbiasedness tests above have the power to fail.
    """
    scene = load_scene("cornell_3al")
    st = dataclasses.replace(BASE, bias_temporal="off", bias_spatial="off", candidate_visibility=True)
    v = _vanilla_means(scene, 1.0)
    d = _restir_means(scene, st, 1.0, spatial_samples=4, disocclusion_boost=4) - v
    t, t_crit = paired_t(d)
    print(f"off-mode relative bias on cornell_3al (moving camera): {d.mean() / v.mean():+.4f} (t = {t:.1f})")
    assert t > t_crit


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("orbit", [0.0, 1.0], ids=["static", "moving"])
def test_restir_2d_tile_pool_unbiased(orbit):
    """restir_2d: fresh K-RIS + screen-tile pool (Basic MIS against the writers), no candidate visibility."""
    scene = load_scene("cornell_32pl")
    st = dataclasses.replace(PRESETS["restir_2d"][0], candidate_visibility=False, slots_per_cell=16, pool_tile=8,
                             max_k_pool=8, bayer_n=2, max_spatial_samples=2)
    cfg = RenderConfig(variant="restir_2d", width=RES, height=RES, restir=st)
    out = []
    for s in range(SEEDS):
        r = render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False,
                   params=make_params(s + 1, cfg, camera_orbit=orbit, k_pool=8, n_local=4))
        assert r.stats["nonfinite"] == 0
        out.append(r.image.mean(dtype=np.float64))
    d = np.array(out) - _vanilla_means(scene, orbit)
    t, t_crit = paired_t(d)
    assert t < t_crit, (d.mean(), t, t_crit)


@pytest.mark.slow
def test_restir_2d_pool_fills_and_is_deterministic():
    scene = load_scene("cornell_3al")
    cfg = RenderConfig(variant="restir_2d", width=16, height=16)
    a = render(scene, cfg, 2, seed=4, warmup=16, timing=False)
    b = render(scene, cfg, 2, seed=4, warmup=16, timing=False)
    assert np.array_equal(a.image, b.image)  # same config + seed -> the same image, bit for bit
    assert a.stats["nonfinite"] == 0


@pytest.mark.slow
def test_restir_3d_world_pool_finite_deterministic_and_footprint_zero_disables():
    scene = load_scene("cornell_3al")
    cfg = RenderConfig(variant="restir_3d", width=16, height=16)
    a = render(scene, cfg, 2, seed=5, warmup=16, timing=False)
    b = render(scene, cfg, 2, seed=5, warmup=16, timing=False)
    assert np.array_equal(a.image, b.image) and a.stats["nonfinite"] == 0 and a.image.max() > 0
    off = render(scene, cfg, 2, seed=5, warmup=16, timing=False, params=make_params(5, cfg, footprint_px=0.0))
    assert off.stats["nonfinite"] == 0
    # With the pool off no pool draws are candidates: fewer visibility queries per frame.
    assert off.stats["vis_queries"] < a.stats["vis_queries"]


def _restir_3d_images(scene, convention, footprint_px):
    st = dataclasses.replace(PRESETS["restir_3d"][0], candidate_visibility=False, read_convention=convention,
                             slots_per_cell=16, max_k_pool=8, bayer_n=2, max_spatial_samples=2, hash_capacity=1024)
    cfg = RenderConfig(variant="restir_3d", width=RES, height=RES, restir=st)
    out = []
    for s in range(SEEDS):
        r = render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False,
                   params=make_params(s + 1, cfg, k_pool=8, n_local=2, footprint_px=footprint_px))
        assert r.stats["nonfinite"] == 0
        out.append(r.image.astype(np.float64).mean(-1))
    return np.array(out)


def _vanilla_images(scene):
    cfg = RenderConfig(variant="vanilla", sampler="power", width=RES, height=RES)
    return np.array([render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False).image.astype(np.float64)
                     .mean(-1) for s in range(SEEDS)])


@pytest.mark.slow
@pytest.mark.stat(2)  # reader_eval in both halves; the two writer_pdf assertions are power tests
def test_read_convention_diagnosis_reproduces():
    """The notebook's writer-pdf firefly diagnosis, with its sign.

    Large world cells (footprint 512 px: the whole Cornell box is one cell, every reader reads every
    writer).  ``conv_b_writer_pdf`` weights a slot by p_hat / pdf_writer instead of p_hat / pdf_reader,
    off by pdf_reader / pdf_writer = (r_r^2 / cos_r) / (r_w^2 / cos_w) (distance and cosine at the
    light): readers *farther* from the light than the cell's writers (large r^2 / cos) come out too
    bright, nearer ones too dark.  The pixels are split at the median of r^2 / cos to the light's
    centre; per half a paired t-test against vanilla (``ALPHA`` each): reader_eval unbiased in both
    halves, writer_pdf significantly bright in the far half and dark in the near half.
    """
    from restirjax.accel import build_accel
    from restirjax.integrators.gbuffer import camera_at, primary

    scene = load_scene("cornell_1al")
    cam = camera_at(scene, jnp.uint32(0), jnp.float32(0.0))
    g = primary(scene, build_accel(scene), Screen(RES, RES), jnp.uint32(1), jnp.uint32(0), cam)
    d = np.asarray(g.x) - np.array([278.0, 548.3, 279.5])  # from the light's centre
    r2 = (d**2).sum(-1)
    below = np.asarray(g.hit) & (d[:, 1] < -1.0)  # the one-sided light shines downward
    cos_l = np.clip(-d[:, 1] / np.sqrt(r2), 1e-3, None)
    gfac = (r2 / cos_l)[below]
    far = np.zeros(RES * RES, bool)
    near = np.zeros(RES * RES, bool)
    far[np.flatnonzero(below)[gfac > np.median(gfac)]] = True
    near[np.flatnonzero(below)[gfac <= np.median(gfac)]] = True
    v = _vanilla_images(scene).reshape(SEEDS, -1)
    t_crit = stats.t.ppf(1 - ALPHA / 2, SEEDS - 1)

    def t_of(x, m):
        dd = x[:, m].mean(1) - v[:, m].mean(1)
        return dd.mean() / (dd.std(ddof=1) / np.sqrt(SEEDS))

    ok = _restir_3d_images(scene, "reader_eval", 512.0).reshape(SEEDS, -1)
    assert abs(t_of(ok, far)) < t_crit and abs(t_of(ok, near)) < t_crit
    bad = _restir_3d_images(scene, "conv_b_writer_pdf", 512.0).reshape(SEEDS, -1)
    assert t_of(bad, far) > t_crit, t_of(bad, far)  # too bright where readers are farther than writers
    assert t_of(bad, near) < -t_crit, t_of(bad, near)  # too dark where they are nearer


# ---------------------------------------------------------------------------------------------------
# Pool fill switches: pre-pass, pool-only, Bitterli RIS at insert


def test_writer_lanes_are_exactly_the_bayer_phase():
    from restirjax.restir import pool

    for w, h, n in ((16, 16, 4), (13, 7, 4), (9, 5, 2), (6, 6, 1), (20, 11, 8)):
        b = np.asarray(pool.bayer_matrix(n))
        yy, xx = np.mgrid[0:h, 0:w]
        for phase in range(n * n):
            lane, valid = pool.writer_lanes(w, h, n, jnp.int32(phase))
            got = np.sort(np.asarray(lane)[np.asarray(valid)])
            want = np.flatnonzero(b[yy % n, xx % n] == phase)
            assert np.array_equal(got, want), (w, h, n, phase)


def _pool_means(scene, switches, **knobs):
    st = dataclasses.replace(PRESETS["restir_3d"][0], candidate_visibility=False, slots_per_cell=16, max_k_pool=8,
                             bayer_n=2, max_spatial_samples=2, max_k_pre=16, **switches)
    cfg = RenderConfig(variant="restir_3d", width=RES, height=RES, restir=st)
    out = []
    for s in range(SEEDS):
        r = render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False,
                   params=make_params(s + 1, cfg, k_pool=8, n_local=2, **knobs))
        assert r.stats["nonfinite"] == 0
        out.append(r.image.mean(dtype=np.float64))
    return np.array(out), r


@pytest.mark.slow
@pytest.mark.stat(1)
@pytest.mark.parametrize("switches,knobs", [
    (dict(prepass=True, prepass_sampler="pdf_mipmap"), dict(k_pre=12)),
    (dict(fresh=False), {}),
], ids=["prepass_pdf_mipmap", "pool_only"])
def test_pool_fill_switches_unbiased(switches, knobs):
    """The pre-pass (a second writer set with its own sampler: Basic MIS still sums to one over the
    inputs) and pool-only (no fresh winner in the merge) stay unbiased (paired t at ``ALPHA``)."""
    scene = load_scene("cornell_32pl")
    m, _ = _pool_means(scene, switches, **knobs)
    t, t_crit = paired_t(m - _vanilla_means(scene, 0.0))
    assert t < t_crit, (t, t_crit)


@pytest.mark.slow
def test_prepass_counts_its_candidates_and_bitterli_insert_runs():
    scene = load_scene("cornell_3al")
    base = dataclasses.replace(PRESETS["restir_3d"][0], max_k_pre=16)
    cfgs = {k: RenderConfig(variant="restir_3d", width=16, height=16, restir=dataclasses.replace(base, **sw))
            for k, sw in (("off", {}), ("pre", dict(prepass=True)), ("ris", dict(insert="bitterli_ris")))}
    off = render(scene, cfgs["off"], 2, seed=3, warmup=4, timing=False)
    pre = render(scene, cfgs["pre"], 2, seed=3, warmup=4, timing=False, params=make_params(3, cfgs["pre"], k_pre=16))
    ris = render(scene, cfgs["ris"], 2, seed=3, warmup=4, timing=False)
    # 16x16 px, Bayer 4x4: 16 writers per frame x 16 pre-pass candidates x 2 frames, on hit pixels only.
    extra = pre.stats["vis_queries"] - off.stats["vis_queries"]
    assert 0 < extra <= 16 * 16 * 2
    for r in (pre, ris):
        assert r.stats["nonfinite"] == 0 and r.image.max() > 0
    assert not np.array_equal(ris.image, off.image)


def test_pool_switch_validation():
    from restirjax.render import ConfigError
    from restirjax.restir.config import RestirConfigError

    with pytest.raises(RestirConfigError, match="pool.prepass_sampler"):
        dataclasses.replace(PRESETS["restir_3d"][0], prepass_sampler="bogus")
    with pytest.raises(RestirConfigError, match="pool.insert"):
        dataclasses.replace(PRESETS["restir_3d"][0], insert="merge")
    cfg = RenderConfig(variant="restir_3d", width=8, height=8,
                       restir=dataclasses.replace(PRESETS["restir_3d"][0], prepass=True, max_k_pre=16))
    with pytest.raises(ConfigError, match=r"k_pre=17 outside \[0, 16\]"):
        make_params(0, cfg, k_pre=17)


@pytest.mark.slow
@pytest.mark.stat(1)
def test_restir_3d_reader_eval_unbiased_moving_camera():
    """Canonical restir_3d (reader-eval pool reads at 16 px cells) under the animated camera path."""
    scene = load_scene("cornell_3al")
    st = dataclasses.replace(PRESETS["restir_3d"][0], candidate_visibility=False, slots_per_cell=16, max_k_pool=8,
                             bayer_n=2, max_spatial_samples=2)
    cfg = RenderConfig(variant="restir_3d", width=RES, height=RES, restir=st)
    out = []
    for s in range(SEEDS):
        r = render(scene, cfg, FRAMES, seed=s + 1, warmup=WARMUP, timing=False,
                   params=make_params(s + 1, cfg, camera_orbit=1.0, k_pool=8, n_local=2))
        out.append(r.image.mean(dtype=np.float64))
    t, t_crit = paired_t(np.array(out) - _vanilla_means(scene, 1.0))
    assert t < t_crit, (t, t_crit)


@pytest.mark.slow
@pytest.mark.parametrize("mods,knobs", [
    (dict(slots_per_cell=1, max_k_pool=1), dict(k_pool=1)),
    (dict(slots_per_cell=4096, max_k_pool=64, hash_capacity=64), dict(k_pool=64)),  # 64 buckets: 16 MB of pool
    ({}, dict(k_pool=0)),
    (dict(hash_capacity=2), {}),  # far more cells than buckets
], ids=["slots1", "slots4096", "k_pool0", "hash2"])
def test_restir_3d_pool_extremes(mods, knobs):
    from restirjax import render as R
    from restirjax.accel import build_accel

    scene = load_scene("cornell_3al")
    st = dataclasses.replace(PRESETS["restir_3d"][0], **mods)
    cfg = RenderConfig(variant="restir_3d", width=16, height=16, restir=st)
    sc = R.prepare(scene, cfg)
    acc = build_accel(sc)
    p = make_params(2, cfg, **knobs)
    state = R.init_state(cfg, sc)
    total = 0
    for i in range(6):
        state, L, s = R.frame(cfg, sc, acc, state, p, jnp.uint32(i))
        total += int(s.pool_collisions)
        assert int(s.nonfinite) == 0 and np.all(np.isfinite(np.asarray(L)))
    P = state.pool
    for a in (P.res.W, P.res.M, P.res.p_hat, P.res.uv, P.surf.x):
        assert np.all(np.isfinite(np.asarray(a)))  # pool slots never hold NaN/Inf
    assert np.all(np.asarray(P.res.W) >= 0)
    if mods.get("hash_capacity") == 2:
        assert total > 0  # collisions are counted, not merged
    elif "hash_capacity" not in mods:
        assert total == 0  # the default table holds this screen's cells


def test_k_pool_above_slots_is_rejected():
    from restirjax.render import ConfigError

    cfg = RenderConfig(variant="restir_3d", width=8, height=8,
                       restir=dataclasses.replace(PRESETS["restir_3d"][0], slots_per_cell=8, max_k_pool=32))
    with pytest.raises(ConfigError, match=r"k_pool=9 outside \[0, 8\]"):
        make_params(0, cfg, k_pool=9)
