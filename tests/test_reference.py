"""The cached cornell_1al reference against an independent plain-numpy Monte-Carlo estimator.

The numpy estimator shares nothing with the renderer but the scene's triangles and camera numbers:
its own camera rays, Moller-Trumbore intersection, area-uniform light sampling without MIS or BSDF
sampling.  Both estimate the same DI quantity (emission seen + one-bounce direct light).  Test:
per 8x8-pixel block and channel, a two-sample Z-test of the block means; Sidak-corrected to a
family-wise false-alarm rate ``ALPHA`` (tests/conftest.py), fixed seeds.

Also the reference key (docstring, comment and formatting edits keep it, code edits change it; a
traced fresh render runs no module outside it) and the rejection of NaN/Inf, black and constant
references, rendered or cached.
"""
from __future__ import annotations

import ast
import json
import math
import os
import re
import shutil
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

import restirjax.reference as R
from restirjax.reference import ensure_reference
from restirjax.scene import load_scene

from conftest import ALPHA

RES = 64
BLOCK = 8
NP_SPP = 48
REF_SPP = 256


def _intersect(o, d, tris):
    """Closest hit (t, tri) of rays (N,3) against triangles (T,3,3); Moller-Trumbore in float64."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("ntk,tk->nt", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o[:, None, :] - v0[None]
    u = np.einsum("ntk,ntk->nt", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("nk,ntk->nt", d, q) * inv
    t = np.einsum("tk,ntk->nt", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    t = np.where(hit, t, np.inf)
    idx = np.argmin(t, axis=1)
    return t[np.arange(len(o)), idx], np.where(np.isfinite(t.min(1)), idx, -1)


def numpy_di(scene, res, spp, seed):
    rng = np.random.default_rng(seed)
    tris = np.asarray(scene.tri_verts, np.float64)
    ng = np.asarray(scene.tri_normal, np.float64)
    mat = np.asarray(scene.tri_mat)
    albedo = np.asarray(scene.mat_albedo, np.float64)
    emis = np.asarray(scene.mat_emission, np.float64)
    lt = np.asarray(scene.light_tri)
    la = np.asarray(scene.tri_area, np.float64)[lt]
    area_total = la.sum()
    # Camera from the Cornell facts: (278, 273, -800) looking +z, up +y, vfov 39.3077 deg, right = -x.
    eye = np.array([278.0, 273.0, -800.0])
    th = math.tan(math.radians(39.3077) / 2)
    jj, ii = np.meshgrid(np.arange(res), np.arange(res))
    ii, jj = ii.ravel(), jj.ravel()
    out = np.zeros((spp, res * res, 3))
    for s in range(spp):
        jx, jy = rng.random(res * res), rng.random(res * res)
        sx = (2 * (jj + jx) / res - 1) * th
        sy = (1 - 2 * (ii + jy) / res) * th
        d = np.stack([-sx, sy, np.ones_like(sx)], 1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(eye, d.shape)
        t, tri = _intersect(o, d, tris)
        hit = tri >= 0
        x = o + np.where(hit, t, 0)[:, None] * d
        n = ng[np.maximum(tri, 0)]
        n = np.where((np.einsum("nk,nk->n", n, -d) >= 0)[:, None], n, -n)
        m = mat[np.maximum(tri, 0)]
        L = np.where((hit & (np.einsum("nk,nk->n", ng[np.maximum(tri, 0)], -d) > 0))[:, None], emis[m], 0.0)
        # Light sample: triangle by area, point uniform on it.
        k = np.searchsorted(np.cumsum(la) / area_total, rng.random(len(o)), side="right").clip(0, len(lt) - 1)
        lv = tris[lt[k]]
        a, b = rng.random(len(o)), rng.random(len(o))
        sa = np.sqrt(a)
        y = lv[:, 0] + (sa * (1 - b))[:, None] * (lv[:, 1] - lv[:, 0]) + (sa * b)[:, None] * (lv[:, 2] - lv[:, 0])
        w = y - x
        r = np.linalg.norm(w, axis=1)
        w /= np.maximum(r, 1e-12)[:, None]
        cos_x = np.einsum("nk,nk->n", n, w)
        cos_l = -np.einsum("nk,nk->n", ng[lt[k]], w)
        live = hit & (cos_x > 0) & (cos_l > 0)
        ts, _ = _intersect(x + n * 1e-2, w, tris)
        vis = ts >= r * (1 - 1e-5) - 2e-2
        le = emis[mat[lt[k]]]
        contrib = le * (albedo[m] / math.pi) * (cos_x * cos_l / (r * r) * area_total)[:, None]
        L = L + np.where((live & vis)[:, None], contrib, 0.0)
        out[s] = L
    return out.reshape(spp, res, res, 3)


def block(a):
    h = a.shape[-3] // BLOCK
    return a.reshape(*a.shape[:-3], h, BLOCK, h, BLOCK, 3).mean(axis=(-4, -2))


@pytest.mark.slow
@pytest.mark.stat(1)
def test_reference_matches_numpy_bruteforce(results_dir):
    scene = load_scene("cornell_1al")
    ref, var, path = ensure_reference(scene, RES, RES, spp=REF_SPP, results_dir=results_dir)
    assert path.exists() and np.all(np.isfinite(ref))
    # Cached: a second call reads the file instead of rendering.
    ref2, _, path2 = ensure_reference(scene, RES, RES, spp=REF_SPP, results_dir=results_dir)
    assert path2 == path and np.array_equal(ref, ref2)

    samples = numpy_di(scene, RES, NP_SPP, seed=1234)
    np_mean = block(samples.mean(0))
    # Per-block variance of the mean: the pixel samples inside a block are independent.
    np_var = block(samples.var(0, ddof=1)) / (BLOCK * BLOCK) / NP_SPP
    ref_var = block(var) / (BLOCK * BLOCK) / REF_SPP
    z = np.abs(block(ref) - np_mean) / np.sqrt(np_var + ref_var + 1e-20)
    z_crit = stats.norm.ppf(1 - (1 - (1 - ALPHA) ** (1 / z.size)) / 2)
    assert np.all(z < z_crit), (z.max(), z_crit)
    # Not a vacuous test: the image has real signal and the two means are close in aggregate.
    assert ref.mean() > 0.05
    assert abs(ref.mean() / samples.mean() - 1) < 0.02


# ---------------------------------------------------------------------------------------------------
# The reference key: what it covers, and that only code (not docstrings or comments) changes it


def test_normalized_source_ignores_docstrings_comments_and_formatting():
    a = '''"""Module doc."""
import math


class C:
    """Class doc."""

    def f(self, x):
        """Function doc."""
        return math.sqrt(x) + 1  # a comment
'''
    b = '''"""A rewritten module docstring,
over two lines."""
# a new comment
import math
class C:
    """Other class doc."""
    def f(self,
          x):
        """Other function doc.

        With a paragraph."""
        return math.sqrt( x ) + 1
'''
    assert R.normalized_source(a) == R.normalized_source(b)
    assert R.normalized_source(a) == R.normalized_source(a.replace('        """Function doc."""\n', ""))
    # Code changes: an operator, a constant, a string that is a value and not a docstring.
    assert R.normalized_source(a) != R.normalized_source(a.replace("+ 1", "+ 2"))
    assert R.normalized_source(a) != R.normalized_source(a.replace("sqrt(x)", "sqrt(abs(x))"))
    assert R.normalized_source('X = "a"\n') != R.normalized_source('X = "b"\n')
    assert R.normalized_source('def f():\n    return "a"\n') != R.normalized_source('def f():\n    return "b"\n')


def _package_copy(tmp_path):
    dst = tmp_path / "restirjax"
    for f in R.code_files(everything=True):
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(R.PACKAGE_ROOT / f, dst / f)
    return dst


def _keys(root):
    return {e: R.hash_sources(root, R.code_files(e, root=root)) for e in (False, True)}


def test_docstring_and_comment_edits_keep_both_keys_code_edits_change_them(tmp_path):
    root = _package_copy(tmp_path)
    base = _keys(root)
    assert base == {e: R.code_version(e) for e in (False, True)}  # the copy hashes like the package
    render = root / "render.py"
    src = render.read_text()
    tree = ast.parse(src)
    docs = [ast.get_docstring(n, clean=False) for n in [tree, *ast.walk(tree)]
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef))]
    docs = [d for d in docs if d and src.count(d) == 1]
    assert len(docs) >= 3  # the module's and some of its classes' and functions'
    edited = src
    for i, d in enumerate(docs):
        edited = edited.replace(d, f"Edited docstring {i}.\n\n    With a second paragraph.", 1)
    edited = "# a leading comment\n" + edited.replace("\n\n\n", "\n\n\n# a comment line\n\n\n", 1) + "\n# the end\n"
    render.write_text(edited)
    assert _keys(root) == base
    render.write_text(edited + "_EXTRA_FOR_THIS_TEST = 1\n")
    changed = _keys(root)
    assert changed[False] != base[False] and changed[True] != base[True]
    render.write_text(src)
    # The run key covers the ReSTIR modules, the reference key does not.
    restir = next(f for f in R.code_files(True) if f.startswith("restir/"))
    (root / restir).write_text((root / restir).read_text() + "\nEXTRA = 1\n")
    changed = _keys(root)
    assert changed[False] == base[False] and changed[True] != base[True]


def test_reference_key_covers_every_module_but_the_excluded_ones(tmp_path):
    files = R.code_files()
    everything = R.code_files(everything=True)
    assert set(files) < set(everything)
    for f in ("render.py", "reference.py", "types.py", "rng.py", "sampling.py", "bsdf.py", "accel/__init__.py",
              "accel/brute.py", "accel/bvh.py", "accel/tri.py", "accel/embree.py", "scene/scene.py",
              "integrators/vanilla.py", "integrators/gbuffer.py", "lights/samplers.py", "io/exr.py"):
        assert f in files, f
    for f in set(everything) - set(files):
        assert f.startswith(("restir/", "metrics/")) or f in ("integrators/rtxdi.py", "__main__.py"), f
    # A module added later is covered without touching the list; one under an excluded folder is not.
    for f in ("geometry.py", "rayquery.py", "restir/new.py", "metrics/new.py", "__main__.py", "accel/new.py"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("X = 1\n")
    assert R.code_files(root=tmp_path) == ("accel/new.py", "geometry.py", "rayquery.py")


_TRACE = r"""
import json, os, sys
import restirjax.reference as R
from restirjax.accel import build_accel, embree
from restirjax.scene import load_scene

root = str(R.PACKAGE_ROOT) + os.sep
ran = set()
mon = sys.monitoring
tool = next(i for i in range(6) if mon.get_tool(i) is None)
mon.use_tool_id(tool, "restirjax-reference-coverage")


def start(code, offset):  # every code object's first start, in any thread, at trace time too
    f = os.path.realpath(code.co_filename)
    if f.startswith(root):
        ran.add(os.path.relpath(f, root).replace(os.sep, "/"))
    return mon.DISABLE


mon.register_callback(tool, mon.events.PY_START, start)
mon.set_events(tool, mon.events.PY_START)
scene = load_scene("cornell_1al")
for sampler, backend in json.loads(sys.argv[2]):
    if backend == "embree" and not embree.HAVE_EMBREE:
        continue
    kw = dict(spp=2, sampler=sampler, results_dir=os.path.join(sys.argv[1], backend))
    accel = None if backend == "auto" else build_accel(scene, backend=backend)
    mean, _, path = R.ensure_reference(scene, 4, 4, accel=accel, **kw)  # renders: a fresh jit trace
    again, _, path2 = R.ensure_reference(scene, 4, 4, accel=accel, **kw)  # reads the cache back
    assert path2 == path and (mean == again).all()
mon.set_events(tool, 0)
print(json.dumps({"ran": sorted(ran), "key": list(R.code_files())}))
"""


@pytest.mark.parametrize("cases", [
    [("power", "auto")],
    # The samplers with modules of their own, and the other two ray-query backends.
    pytest.param([("light_bvh", "auto"), ("pdf_mipmap", "auto"), ("power", "bvh"), ("power", "embree")],
                 marks=pytest.mark.slow),
], ids=["power-brute", "other-samplers-and-backends"])
def test_reference_render_runs_only_modules_in_its_key(tmp_path, cases):
    """A fresh process renders tiny references with every restirjax code object's first execution
    recorded (sys.monitoring: all threads, Python run at JAX trace time included); each file that ran
    must be one the reference key hashes."""
    env = {**os.environ, "RESTIRJAX_CACHE": str(tmp_path / "cache")}
    p = subprocess.run([sys.executable, "-c", _TRACE, str(tmp_path / "results"), json.dumps(cases)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    ran, key = set(out["ran"]), set(out["key"])
    # The trace saw the estimator (not a vacuous check): the frame, the shading, ray queries, the cache.
    assert {"render.py", "reference.py", "integrators/vanilla.py", "integrators/gbuffer.py", "accel/brute.py",
            "lights/samplers.py", "types.py", "io/exr.py"} <= ran, sorted(ran)
    if len(cases) > 1:
        assert {"accel/bvh.py", "lights/light_bvh.py", "lights/pdf_mipmap.py"} <= ran, sorted(ran)
    assert ran <= key, f"modules the reference ran but its key does not hash: {sorted(ran - key)}"


# ---------------------------------------------------------------------------------------------------
# Invalid references are rejected, never cached


def _fake_accumulate(value, nonfinite=0):
    def accumulate(cfg, scene, accel, state, params, frame0, n):
        a = np.broadcast_to(np.asarray(value, np.float32), (cfg.height, cfg.width, 3)) * int(n)
        return state, a, a * a / max(int(n), 1), SimpleNamespace(nonfinite=nonfinite)
    return accumulate


def _ramp():
    return np.linspace(0.1, 1.0, 4 * 4 * 3, dtype=np.float32).reshape(4, 4, 3)


@pytest.mark.parametrize("value,nonfinite,match", [
    (np.where(np.arange(48).reshape(4, 4, 3) == 5, np.nan, 0.5), 0, r"1 non-finite \(NaN/Inf\) pixel\(s\) of 16"),
    (np.where(np.arange(48).reshape(4, 4, 3) % 6 == 0, np.inf, 0.5), 0, r"8 non-finite \(NaN/Inf\) pixel\(s\) of 16"),
    (_ramp(), 3, r"0 non-finite \(NaN/Inf\) pixel\(s\) of 16 and 3 non-finite pixel sample\(s\) dropped"),
    (0.0, 0, "entirely black"),
    (0.25, 0, "constant"),
], ids=["nan", "inf", "dropped", "black", "constant"])
def test_invalid_render_raises_and_caches_nothing(monkeypatch, results_dir, value, nonfinite, match):
    monkeypatch.setattr(R, "accumulate", _fake_accumulate(value, nonfinite))
    scene = load_scene("cornell_1al")
    with pytest.raises(R.InvalidReference, match=match) as e:
        R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    msg = str(e.value)
    assert "cornell_1al" in msg and "4x4" in msg and "nothing was cached" in msg
    assert isinstance(e.value, ValueError)
    assert not results_dir.exists() or not [p for p in results_dir.rglob("*") if p.is_file()]


def test_valid_fake_render_is_cached_and_read_back(monkeypatch, results_dir):
    monkeypatch.setattr(R, "accumulate", _fake_accumulate(_ramp()))
    scene = load_scene("cornell_1al")
    mean, var, path = R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    np.testing.assert_allclose(mean, _ramp(), rtol=1e-6)
    monkeypatch.setattr(R, "accumulate", None)  # a second call must not render
    again, _, path2 = R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    assert path2 == path and np.array_equal(again, mean)


@pytest.mark.parametrize("image,match", [
    (np.where(np.arange(48).reshape(4, 4, 3) < 7, np.nan, _ramp()), r"3 non-finite \(NaN/Inf\) pixel\(s\) of 16"),
    (np.zeros((4, 4, 3)), "entirely black"),
    (np.full((4, 4, 3), 2.0), "constant"),
], ids=["nan", "black", "constant"])
def test_invalid_cached_reference_is_moved_aside_and_rendered_afresh(monkeypatch, results_dir, caplog, image,
                                                                     match):
    import logging

    from restirjax.io import read_exr, write_exr

    scene = load_scene("cornell_1al")
    d = R.reference_dir(results_dir) / scene.name
    path = d / f"{R.reference_key(scene, 4, 4, 8)}.exr"
    write_exr(path, image.astype(np.float32))
    write_exr(path.with_suffix(".var.exr"), np.ones((4, 4, 3), np.float32))
    monkeypatch.setattr(R, "accumulate", _fake_accumulate(_ramp()))
    caplog.set_level(logging.WARNING)
    mean, _var, path2 = R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    assert path2 == path
    np.testing.assert_allclose(mean, _ramp(), rtol=1e-6)
    (moved,) = d.glob(path.name + ".corrupt-*")
    np.testing.assert_array_equal(read_exr(moved), image.astype(np.float32))  # kept, never deleted
    msgs = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert any(str(path) in m and re.search(match, m) and "cornell_1al" in m and "4x4" in m for m in msgs), msgs


def test_invalid_cached_reference_whose_fresh_render_is_invalid_raises(monkeypatch, results_dir):
    from restirjax.io import write_exr

    scene = load_scene("cornell_1al")
    path = R.reference_dir(results_dir) / scene.name / f"{R.reference_key(scene, 4, 4, 8)}.exr"
    write_exr(path, np.zeros((4, 4, 3), np.float32))
    write_exr(path.with_suffix(".var.exr"), np.ones((4, 4, 3), np.float32))
    monkeypatch.setattr(R, "accumulate", _fake_accumulate(0.25))
    with pytest.raises(R.InvalidReference, match="constant.*nothing was cached"):
        R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    assert not path.exists() and list(path.parent.glob(path.name + ".corrupt-*"))


def test_cached_reference_whose_frames_dropped_samples_is_rendered_afresh(monkeypatch, results_dir, caplog):
    import logging

    monkeypatch.setattr(R, "accumulate", _fake_accumulate(_ramp()))
    scene = load_scene("cornell_1al")
    _, _, path = R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    meta = path.with_suffix(".json")
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "nonfinite": 2}))  # e.g. an older writer's file
    caplog.set_level(logging.WARNING)
    mean, _, path2 = R.ensure_reference(scene, 4, 4, spp=8, results_dir=results_dir)
    assert path2 == path and json.loads(meta.read_text())["nonfinite"] == 0
    np.testing.assert_allclose(mean, _ramp(), rtol=1e-6)
    assert any(str(path) in r.getMessage() and re.search(r"2 non-finite pixel sample\(s\) dropped", r.getMessage())
               for r in caplog.records)
    assert len(list(path.parent.glob("*.corrupt-*"))) == 3  # mean, variance and settings file, all kept


def test_check_reference_accepts_one_pixel_and_a_real_image():
    R.check_reference(np.full((1, 1, 3), 0.5), np.zeros((1, 1, 3)), "one pixel")  # one pixel: constant is fine
    R.check_reference(_ramp(), np.zeros((4, 4, 3)), "ramp")
    with pytest.raises(R.InvalidReference, match="entirely black"):
        R.check_reference(np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), "one black pixel")
