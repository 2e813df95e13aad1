"""EXR / PNG I/O: bit-exact float32 round trip, atomic writes, clear errors."""
import os

import numpy as np
import pytest

from restirjax.io import ImageReadError, read_exr, write_exr, write_png


def _special_image():
    rng = np.random.default_rng(0)
    img = rng.lognormal(0.0, 3.0, (7, 5, 3)).astype(np.float32)
    flat = img.reshape(-1)
    flat[:10] = [0.0, -0.0, 1e-45, np.finfo(np.float32).tiny, 1e-30, 1e6, 3.0e38, -2.5, 1.0, 0.1]
    return img


def test_exr_round_trip_is_bit_exact(tmp_path):
    img = _special_image()
    path = tmp_path / "a" / "b" / "img.exr"  # parents are created
    assert write_exr(path, img) == path
    back = read_exr(path)
    assert back.dtype == np.float32 and back.shape == img.shape
    assert np.array_equal(back.view(np.uint32), img.view(np.uint32))  # bit-exact, incl. -0 and denormals
    assert sorted(os.listdir(path.parent)) == ["img.exr"]  # no temp file left behind


def test_exr_header_is_float_rgb_zip(tmp_path):
    import OpenEXR

    path = tmp_path / "img.exr"
    write_exr(path, _special_image())
    f = OpenEXR.File(str(path), separate_channels=True)
    h = f.header()
    assert h["compression"] == OpenEXR.ZIP_COMPRESSION
    ch = f.channels()
    assert sorted(ch) == ["B", "G", "R"]
    assert all(c.pixels.dtype == np.float32 for c in ch.values())


def test_exr_overwrite_and_jax_input(tmp_path):
    import jax.numpy as jnp

    path = tmp_path / "img.exr"
    write_exr(path, np.zeros((3, 4, 3), np.float32))
    write_exr(str(path), jnp.ones((2, 2, 3)))
    assert np.array_equal(read_exr(path), np.ones((2, 2, 3), np.float32))


def test_read_exr_accepts_rgb_array_half_and_rgba(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(1)
    img = rng.random((4, 6, 3)).astype(np.float32)
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(hdr, {"RGB": img}).write(str(tmp_path / "rgb.exr"))
    assert np.array_equal(read_exr(tmp_path / "rgb.exr"), img)
    half = {c: img[..., i].astype(np.float16) for i, c in enumerate("RGB")}
    OpenEXR.File(hdr, half).write(str(tmp_path / "half.exr"))
    np.testing.assert_array_equal(read_exr(tmp_path / "half.exr"), img.astype(np.float16).astype(np.float32))
    rgba = np.concatenate([img, np.ones((4, 6, 1), np.float32)], axis=-1)
    OpenEXR.File(hdr, {"RGBA": rgba}).write(str(tmp_path / "rgba.exr"))
    assert np.array_equal(read_exr(tmp_path / "rgba.exr"), img)


def test_read_exr_errors_name_the_file(tmp_path):
    import OpenEXR

    missing = tmp_path / "nope.exr"
    with pytest.raises(FileNotFoundError, match="nope.exr"):
        read_exr(missing)
    bad = tmp_path / "corrupt.exr"
    bad.write_bytes(b"this is not an exr file" * 8)
    with pytest.raises(ImageReadError, match="corrupt.exr"):
        read_exr(bad)
    trunc = tmp_path / "trunc.exr"
    write_exr(trunc, np.ones((64, 64, 3), np.float32))
    trunc.write_bytes(trunc.read_bytes()[:200])
    with pytest.raises(ImageReadError, match="trunc.exr"):
        read_exr(trunc)
    z = tmp_path / "depth.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Z": np.ones((2, 2), np.float32)}).write(str(z))
    with pytest.raises(ImageReadError, match="depth.exr.*R, G, B"):
        read_exr(z)


def test_write_exr_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        write_exr(tmp_path / "x.exr", np.zeros((4, 4)))
    with pytest.raises(ValueError):
        write_exr(tmp_path / "x.exr", np.zeros((4, 4, 4)))
    assert not any(tmp_path.iterdir())


def test_write_png_size_and_values(tmp_path):
    from PIL import Image

    img = np.zeros((5, 9, 3), np.float32)
    img[0, 0] = 0.5
    img[0, 1] = 1e6
    img[0, 2] = [np.nan, -1.0, 0.25]
    path = tmp_path / "sub" / "prev.png"
    write_png(path, img, exposure=1.0)
    with Image.open(path) as im:
        assert im.size == (9, 5) and im.mode == "RGB" and im.format == "PNG"
        px = np.asarray(im)
    assert tuple(px[0, 0]) == (188, 188, 188)  # round(255 * 0.7353570) for linear 0.5
    assert tuple(px[0, 1]) == (255, 255, 255)
    assert tuple(px[0, 2]) == (0, 0, 137)  # NaN and negative -> 0; 0.25 -> round(255 * 0.5370987)
    assert px[1:].max() == 0
    write_png(path, img, exposure=2.0)  # 0.5 * 2 = 1 -> white
    with Image.open(path) as im:
        assert tuple(np.asarray(im)[0, 0]) == (255, 255, 255)
    assert sorted(os.listdir(path.parent)) == ["prev.png"]
