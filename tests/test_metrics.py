"""Metrics (DESIGN.md §7): Oklab against colour-science, each metric on hand-computed tiny cases."""
import math
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from restirjax.metrics import (
    METRIC_KEYS,
    compute_metrics,
    delta_e_ok,
    display,
    flip_ldr,
    nonfinite_count,
    oklab,
    srgb_decode,
    srgb_encode,
)
from restirjax.metrics.image import _metrics_core

# Ottosson's published linear-sRGB matrices (restir_reference.md §6), for a float64 reference.
M1 = np.array([[0.4122214708, 0.5363325363, 0.0514459929],
               [0.2119034982, 0.6806995451, 0.1073969566],
               [0.0883024619, 0.2817188376, 0.6299787005]])
M2 = np.array([[0.2104542553, 0.7936177850, -0.0040720468],
               [1.9779984951, -2.4285922050, 0.4505937099],
               [0.0259040371, 0.7827717662, -0.8086757660]])


def _colour_oklab(rgb):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
        xyz = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=False)
        return colour.XYZ_to_Oklab(xyz)


def _hdr(rng, shape, sigma=1.5):
    return rng.lognormal(-1.0, sigma, shape).astype(np.float32)


# ------------------------------------------------------------------ Oklab
def test_oklab_matches_colour_science_on_display_range():
    rng = np.random.default_rng(0)
    x = np.clip(_hdr(rng, (4096, 3)), 0.0, 1.0)
    ref = _colour_oklab(x.astype(np.float64))
    got = np.asarray(oklab(x))
    # colour goes sRGB->XYZ->LMS with matrices derived from primaries/white point, not Ottosson's
    # rounded direct sRGB->LMS matrix; the two routes differ by <= 1.2e-4 in a/b (measured), so 2.5e-4.
    np.testing.assert_allclose(got, ref, atol=2.5e-4, rtol=0)


def test_oklab_matches_float64_evaluation_of_the_same_matrices():
    rng = np.random.default_rng(1)
    x = np.clip(_hdr(rng, (4096, 3)), 0.0, 1.0)
    ref = np.cbrt(x.astype(np.float64) @ M1.T) @ M2.T
    # float32 evaluation of the same formula: a few float32 ulps of values <= ~1 (measured ~3e-7).
    np.testing.assert_allclose(np.asarray(oklab(x)), ref, atol=2e-6, rtol=0)


def test_oklab_known_values():
    lab = np.asarray(oklab(jnp.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])))
    # white: the rows of M1 sum to 1 and M2's first row to 1, other rows to 0, up to 1e-9 rounding
    np.testing.assert_allclose(lab[0], [1.0, 0.0, 0.0], atol=1e-6)
    assert np.array_equal(lab[1], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(_colour_oklab(np.ones(3)), [1.0, 0.0, 0.0], atol=2.5e-4)


def test_oklab_sign_preserving_and_finite_for_negative_and_zero():
    v = jnp.array([[-1.0, -1.0, -1.0], [0.0, 0.0, 0.0], [-1e-30, 0.0, 1e-30], [1e6, 0.0, -1e6]])
    lab = np.asarray(oklab(v))
    assert np.isfinite(lab).all()
    np.testing.assert_allclose(lab[0], [-1.0, 0.0, 0.0], atol=1e-6)  # odd symmetry of cbrt


def test_delta_e_uses_clamped_display_images():
    x = jnp.array([[[2.0, 3.0, 10.0]]])
    r = jnp.array([[[1.0, 1.0, 1.0]]])
    assert float(delta_e_ok(x, r, 1.0)[0, 0]) == 0.0  # both clip to white
    assert float(delta_e_ok(x, r, 0.25)[0, 0]) > 0.0
    assert delta_e_ok(x, r).shape == (1, 1)


# ------------------------------------------------------------------ sRGB transfer
def test_srgb_encode_known_values_and_inverse():
    v = np.array([0.0, 0.0031308, 0.5, 1.0], np.float32)
    np.testing.assert_allclose(srgb_encode(v), [0.0, 0.04045, 0.7353570, 1.0], atol=2e-6)
    u = np.linspace(0, 1, 1001, dtype=np.float32)
    np.testing.assert_allclose(srgb_decode(srgb_encode(u)), u, atol=1e-6)
    np.testing.assert_allclose(np.asarray(srgb_encode(jnp.asarray(u))), srgb_encode(u), atol=1e-6)


# ------------------------------------------------------------------ metrics, hand-computed
def test_identical_images():
    rng = np.random.default_rng(2)
    x = _hdr(rng, (16, 16, 3))
    m = compute_metrics(x, x.copy())
    assert tuple(m) == METRIC_KEYS
    assert m["err_pct"] == 0.0 and m["art5"] == 0.0 and m["rmse"] == 0.0 and m["relmse"] == 0.0
    assert m["psnr"] == math.inf
    assert m["flip"] == 0.0
    assert all(isinstance(v, float) for v in m.values())


def test_single_pixel_firefly():
    h, w = 8, 8
    r = np.full((h, w, 3), 0.5, np.float32)
    x = r.copy()
    x[3, 5] = 1000.0
    m = compute_metrics(x, r, flip=False)
    n = h * w
    assert m["art5"] == pytest.approx(100.0 / n, abs=1e-5)
    assert m["rmse"] == pytest.approx(math.sqrt(3 * 999.5**2 / (3 * n)), rel=1e-6)
    assert m["relmse"] == pytest.approx(3 * 999.5**2 / (0.25 + 0.01) / (3 * n), rel=1e-5)
    # display images differ only at the firefly: 1 vs 0.5 in each channel
    assert m["psnr"] == pytest.approx(10 * math.log10(1.0 / (3 * 0.25 / (3 * n))), abs=1e-4)
    de = float(np.linalg.norm(_colour_oklab(np.ones(3)) - _colour_oklab(np.full(3, 0.5))))
    assert m["err_pct"] == pytest.approx(100.0 * de / n, abs=1e-3)
    assert math.isnan(m["flip"])


def test_err_pct_white_vs_black_is_half():
    r = np.zeros((1, 2, 3), np.float32)
    x = r.copy()
    x[0, 0] = 1.0  # ΔE_OK(white, black) = |(1,0,0) - 0| = 1
    m = compute_metrics(x, r, flip=False)
    assert m["err_pct"] == pytest.approx(50.0, abs=1e-4)
    assert m["art5"] == pytest.approx(50.0)


def test_relmse_and_rmse_by_hand():
    r = np.array([[[0.0, 1.0, 2.0], [0.1, 0.0, 10.0]]], np.float32)
    x = np.array([[[0.1, 1.5, 2.0], [0.0, -0.2, 7.0]]], np.float32)
    d = x.astype(np.float64) - r
    relmse = np.mean(d**2 / (r.astype(np.float64) ** 2 + 0.01))
    # by hand: [0.01/0.01, 0.25/1.01, 0, 0.01/0.02, 0.04/0.01, 9/100.01] / 6
    # (rel 1e-6: the inputs are float32, so 0.1 is not exactly 0.1)
    assert relmse == pytest.approx((1 + 0.25 / 1.01 + 0 + 0.5 + 4 + 9 / 100.01) / 6, rel=1e-6)
    m = compute_metrics(x, r, flip=False)
    assert m["relmse"] == pytest.approx(relmse, rel=1e-5)
    assert m["rmse"] == pytest.approx(math.sqrt((0.01 + 0.25 + 0 + 0.01 + 0.04 + 9) / 6), rel=1e-5)


def test_exposure_is_the_display_scale():
    rng = np.random.default_rng(3)
    r = _hdr(rng, (12, 10, 3))
    x = r * rng.uniform(0.5, 1.5, r.shape).astype(np.float32)
    a = compute_metrics(x, r, exposure=2.0)
    b = compute_metrics(2 * x, 2 * r, exposure=1.0)
    for k in ("err_pct", "art5", "psnr", "flip"):
        assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-6), k


def test_flip_positive_for_different_images_and_uses_srgb_encoded_ldr_input():
    import flip_evaluator

    rng = np.random.default_rng(4)
    r = np.clip(_hdr(rng, (24, 24, 3)), 0, 1)
    x = np.clip(r + 0.1 * rng.standard_normal(r.shape).astype(np.float32), 0, 1)
    f = compute_metrics(x, r)["flip"]
    assert 0.0 < f < 1.0
    # Same as handing FLIP the *linear* display images with inputsRGB=False (it linearises sRGB
    # input itself when inputsRGB=True), i.e. our encode step matches FLIP's decode.
    _, lin, _ = flip_evaluator.evaluate(r, x, "LDR", inputsRGB=False, applyMagma=False)
    assert f == pytest.approx(lin, abs=1e-5)
    assert flip_ldr(x, r) == f


def test_metrics_finite_for_black_and_huge_values():
    z = np.zeros((8, 8, 3), np.float32)
    rng = np.random.default_rng(5)
    big = np.full((8, 8, 3), 1e6, np.float32)
    big[::2] = rng.uniform(0.0, 1.0, big[::2].shape)  # half the rows in display range
    noisy = big * rng.uniform(0.0, 2.0, big.shape).astype(np.float32)
    for x, r in [(z, big), (big, z), (noisy, big), (big, noisy), (z, noisy)]:
        m = compute_metrics(x, r)
        assert all(math.isfinite(v) for v in m.values()), m
    m = compute_metrics(z, z)
    assert m["psnr"] == math.inf
    assert all(math.isfinite(m[k]) for k in METRIC_KEYS if k != "psnr")
    huge = np.full((8, 8, 3), 1e6, np.float32)
    m = compute_metrics(huge, z, flip=False)
    assert m["rmse"] == pytest.approx(1e6, rel=1e-6)
    assert m["relmse"] == pytest.approx(1e12 / 0.01, rel=1e-5)
    assert m["psnr"] == pytest.approx(0.0, abs=1e-6)  # display: white vs black, mse 1


def test_nonfinite_count_and_propagation():
    x = np.ones((4, 4, 3), np.float32)
    assert nonfinite_count(x) == 0
    x[0, 0, 0] = np.nan
    x[1, 1] = np.inf
    assert nonfinite_count(x) == 4
    assert nonfinite_count(jnp.asarray(x)) == 4
    m = compute_metrics(x, np.ones_like(x))
    assert math.isnan(m["rmse"]) and math.isnan(m["flip"])


def test_jax_input_and_single_compilation_per_shape():
    rng = np.random.default_rng(6)
    r = _hdr(rng, (9, 7, 3))
    compute_metrics(r * 1.1, r, flip=False)
    before = _metrics_core._cache_size()
    for e in (0.5, 1.0, 3.0):
        m = compute_metrics(jnp.asarray(r * 0.9), jnp.asarray(r), exposure=e, flip=False)
    assert _metrics_core._cache_size() == before
    assert m["rmse"] > 0


def test_shape_errors():
    with pytest.raises(ValueError, match="shape"):
        compute_metrics(np.zeros((4, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="differ"):
        compute_metrics(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)))


def test_display_transform():
    v = np.array([-1.0, 0.25, 0.5, 2.0], np.float32)
    np.testing.assert_array_equal(display(v, 2.0), [0.0, 0.5, 1.0, 1.0])
