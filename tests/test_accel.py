"""Ray-query backends (brute, JAX BVH, Embree) agree with each other and are watertight.

Fast and CPU-only: fixed seeds, few distinct shapes (each jitted function is compiled once per
accel/ray shape and reused).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from restirjax.accel import (BACKEND_REGISTRY, BACKENDS, Accel, AccelBackend, AccelFallbackWarning, AccelOptions,
                             AccelUnavailableError, Hit, accel_info, build_accel, build_accel_from_tris,
                             closest_hit, get_backend, occluded)
from restirjax.accel import embree as embree_mod
from restirjax.scene.scene import CameraSpec, Material, make_scene

AVAILABLE = ["brute", "bvh"] + (["embree"] if embree_mod.HAVE_EMBREE else [])
N_RAYS = 10000  # 99.99 % agreement allows one differing ray

_ch = jax.jit(closest_hit)
_oc = jax.jit(occluded)


def _random_mesh():
    rng = np.random.default_rng(1)
    c = rng.uniform(-1, 1, (2000, 1, 3))
    tv = c + rng.normal(0, 0.08, (2000, 3, 3))
    ico = trimesh.creation.icosphere(subdivisions=3, radius=1.4)
    return np.concatenate([tv, ico.vertices[ico.faces]]).astype(np.float32)


@pytest.fixture(scope="module")
def mesh():
    return _random_mesh()


@pytest.fixture(scope="module")
def rays():
    rng = np.random.default_rng(2)
    o = rng.uniform(-1.2, 1.2, (N_RAYS, 3)).astype(np.float32)
    d = rng.normal(size=(N_RAYS, 3)).astype(np.float32) * rng.uniform(0.3, 3.0, (N_RAYS, 1)).astype(np.float32)
    d[:50] = 0.0
    d[:50, np.arange(50) % 3] = np.where(np.arange(50) % 2, 1.0, -1.0)  # axis-aligned
    d[50:55] = 0.0  # zero-length
    t_min = np.where(rng.uniform(size=N_RAYS) < 0.3, rng.uniform(0, 0.3, N_RAYS), 0).astype(np.float32)
    t_max = np.where(rng.uniform(size=N_RAYS) < 0.5, np.inf, rng.uniform(0.2, 2.0, N_RAYS)).astype(np.float32)
    return o, d, t_min, t_max


@pytest.fixture(scope="module")
def accels(mesh):
    return {b: build_accel_from_tris(mesh, backend=b, use_cache=False) for b in AVAILABLE}


@pytest.fixture(scope="module")
def results(accels, rays):
    out = {}
    for b, a in accels.items():
        h = jax.block_until_ready(_ch(a, *rays))
        occ = jax.block_until_ready(_oc(a, *rays))
        out[b] = (jax.tree.map(np.asarray, h), np.asarray(occ))
    return out


def _scene(tv, name="t"):
    tv = np.asarray(tv, np.float64)
    faces = np.arange(tv.shape[0] * 3).reshape(-1, 3)
    return make_scene(tv.reshape(-1, 3), faces, np.zeros(len(faces), int), [Material()],
                      CameraSpec(origin=(0, 0, 5), target=(0, 0, 0)), name=name)


def test_backend_selection(mesh):
    small = _scene(mesh[:20])
    big = _scene(mesh)
    assert not small.features.use_bvh and big.features.use_bvh
    assert build_accel(small).kind == "brute"
    expect = "embree" if (jax.default_backend() == "cpu" and embree_mod.HAVE_EMBREE) else "bvh"
    assert build_accel(big, use_cache=False).kind == expect
    assert build_accel(small, backend="bvh", use_cache=False).kind == "bvh"
    with pytest.raises(ValueError, match="unknown accel backend"):
        build_accel(small, backend="optix")


@pytest.mark.parametrize("backend", [b for b in AVAILABLE if b != "brute"])
def test_matches_brute(results, rays, backend):
    (hb, ob), (h, o) = results["brute"], results[backend]
    n = len(hb.tri)
    same = int((h.tri == hb.tri).sum())
    assert same >= 0.9999 * n, f"{backend}: {n - same} of {n} rays hit another triangle"
    both = (h.tri == hb.tri) & (hb.tri >= 0)
    assert both.sum() > 0.3 * n  # the test sees plenty of hits
    # t: 1e-5 relative (absolute 1e-8 for t < 1e-3, where Embree rounds a few ulp differently)
    err = np.abs(h.t[both] - hb.t[both])
    assert np.all(err <= 1e-5 * np.maximum(hb.t[both], 1e-3)), err.max()
    assert np.all(np.abs(h.b1[both] - hb.b1[both]) < 1e-4)
    assert np.all(np.abs(h.b2[both] - hb.b2[both]) < 1e-4)
    assert np.all(np.isinf(h.t[h.tri < 0])) and np.all(np.isfinite(h.t[h.tri >= 0]))
    assert int((o != ob).sum()) <= 0.0001 * n
    # occlusion is consistent with the closest hit
    assert np.array_equal(ob, hb.tri >= 0)


@pytest.mark.parametrize("n_tris", [3, 4, 37])
def test_brute_lowerings_agree(mesh, rays, results, monkeypatch, n_tris):
    """brute's two lowerings (``fused``: the CPU's; ``chunked``: the GPU's) give the same closest triangle
    (lowest id on equal t), t to float32 rounding, the same barycentrics and the same occlusion: one
    block (3, 4 triangles), several blocks with NaN padding (37), and on the full mesh the same triangles
    and occlusion as the fixture's (the default lowering's).  Called eagerly: ``_IMPL`` is read when traced."""
    from restirjax.accel import brute

    acc = build_accel_from_tris(mesh[:n_tris], backend="brute", use_cache=False)
    out = {}
    for impl in ("chunked", "fused"):
        monkeypatch.setattr(brute, "_IMPL", impl)
        h = jax.tree.map(np.asarray, brute.closest_hit(acc, *map(jnp.asarray, rays)))
        out[impl] = (h, np.asarray(brute.occluded(acc, *map(jnp.asarray, rays))))
    (hc, oc), (hf, of) = out["chunked"], out["fused"]
    assert np.array_equal(hc.tri, hf.tri) and np.array_equal(oc, of)
    hit = hc.tri >= 0
    assert np.all(np.abs(hf.t[hit] - hc.t[hit]) <= 1e-5 * np.maximum(hc.t[hit], 1e-3))
    assert np.all(np.isinf(hf.t[~hit])) and np.all(hf.b1[~hit] == 0) and np.all(hf.b2[~hit] == 0)
    assert np.allclose(hf.b1, hc.b1, atol=1e-5) and np.allclose(hf.b2, hc.b2, atol=1e-5)
    if n_tris == 37:  # the fixture's results come from this device's default lowering, on all 3280 triangles
        monkeypatch.setattr(brute, "_IMPL", "auto")
        monkeypatch.setattr(brute, "_IMPL", "chunked" if brute._fused_enabled() else "fused")  # the other one
        full = build_accel_from_tris(mesh, backend="brute", use_cache=False)
        h = brute.closest_hit(full, *rays)  # not through _ch: its jit cache holds the default lowering
        assert np.array_equal(np.asarray(h.tri), results["brute"][0].tri)
        assert np.array_equal(np.asarray(brute.occluded(full, *rays)), results["brute"][1])


@pytest.mark.parametrize("backend", AVAILABLE)
def test_hit_point_and_bounds(results, rays, mesh, backend):
    o, d, t_min, t_max = rays
    h, _ = results[backend]
    hit = h.tri >= 0
    assert np.all((h.t[hit] > t_min[hit]) & (h.t[hit] < t_max[hit]))
    assert not np.any(hit[50:55]), "zero-length directions must miss"
    for f in (h.t, h.b1, h.b2):
        assert not np.any(np.isnan(f))
    tv = mesh[h.tri[hit]]
    b1, b2 = h.b1[hit, None], h.b2[hit, None]
    p_bary = (1 - b1 - b2) * tv[:, 0] + b1 * tv[:, 1] + b2 * tv[:, 2]
    p_ray = o[hit] + h.t[hit, None] * d[hit]
    assert np.abs(p_bary - p_ray).max() < 1e-4
    assert np.all((b1 >= -1e-6) & (b2 >= -1e-6) & (b1 + b2 <= 1 + 1e-6))


def _closed_meshes():
    ico = trimesh.creation.icosphere(subdivisions=2)
    box = trimesh.creation.box(extents=(2, 2, 2))
    return [(ico.vertices, ico.faces, ico.edges_unique), (box.vertices, box.faces, box.edges_unique)]


def _edge_vertex_rays():
    """Rays from interior points straight at every vertex and edge midpoint of closed meshes."""
    out = []
    for verts, faces, edges in _closed_meshes():
        targets = np.concatenate([verts, 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]])])
        tv = verts[faces].astype(np.float32)
        for c in ([0, 0, 0], [0.1, -0.2, 0.05], [-0.3, 0.25, 0.3]):
            o = np.broadcast_to(np.asarray(c, np.float32), targets.shape)
            out.append((tv, o, (targets - o).astype(np.float32)))
    return out


@pytest.mark.parametrize("backend", AVAILABLE)
def test_watertight_edges_and_vertices(backend):
    for tv, o, d in _edge_vertex_rays():
        a = build_accel_from_tris(tv, backend=backend, use_cache=False)
        n = len(o)
        h = _ch(a, o, d, jnp.zeros(n), jnp.full(n, jnp.inf))
        tri = np.asarray(h.tri)
        assert np.all(tri >= 0), f"{backend}: {(tri < 0).sum()} of {n} rays escaped through an edge/vertex"
        np.testing.assert_allclose(np.asarray(h.t), 1.0, rtol=1e-5)
        assert np.all(np.asarray(_oc(a, o, d, jnp.zeros(n), jnp.full(n, jnp.inf))))


@pytest.mark.parametrize("backend", AVAILABLE)
def test_watertight_random_edge_points(backend):
    """Rays from random interior points at random points of edges (and at vertices) of a sphere."""
    rng = np.random.default_rng(5)
    ico = trimesh.creation.icosphere(subdivisions=3)
    v, e = ico.vertices, ico.edges_unique
    n_e, n_v = 6000, 2000
    ei = rng.integers(0, len(e), n_e)
    s = rng.uniform(0, 1, (n_e, 1))
    tgt = np.concatenate([v[e[ei, 0]] * (1 - s) + v[e[ei, 1]] * s, v[rng.integers(0, len(v), n_v)]])
    o = rng.uniform(-0.5, 0.5, (n_e + n_v, 3)).astype(np.float32)
    d = (tgt.astype(np.float32) - o).astype(np.float32)
    a = build_accel_from_tris(v[ico.faces].astype(np.float32), backend=backend, use_cache=False)
    n = len(o)
    tri = np.asarray(_ch(a, o, d, jnp.zeros(n), jnp.full(n, jnp.inf)).tri)
    occ = np.asarray(_oc(a, o, d, jnp.zeros(n), jnp.full(n, jnp.inf)))
    esc_e, esc_v = int((tri[:n_e] < 0).sum()), int((tri[n_e:] < 0).sum())
    assert esc_e == 0, f"{backend}: {esc_e} of {n_e} edge rays escaped"
    if backend == "embree":  # Embree's robust mode still leaks at a few exact vertex hits
        assert esc_v <= 0.01 * n_v, f"embree: {esc_v} of {n_v} vertex rays escaped"
    else:
        assert esc_v == 0, f"{backend}: {esc_v} of {n_v} vertex rays escaped"
    assert np.array_equal(occ, tri >= 0)


def _two_quads():
    q = np.array([[[-1, -1, 0], [1, -1, 0], [1, 1, 0]], [[-1, -1, 0], [1, 1, 0], [-1, 1, 0]]], np.float32)
    q2 = q + np.array([0, 0, 1], np.float32)
    return np.concatenate([q, q2])  # z = 0 (tris 0, 1) and z = 1 (tris 2, 3)


@pytest.mark.parametrize("backend", AVAILABLE)
def test_parallel_tmin_tmax(backend):
    a = build_accel_from_tris(_two_quads(), backend=backend, use_cache=False)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    o = f32([[-5, 0.2, 0], [-5, 0.2, 0.5], [0, -5, 1], [0.3, 0.1, -1], [0.3, 0.1, -1],
             [0.3, 0.1, 0], [0.3, 0.1, 0], [0.3, 0.1, -1], [0.2, 0.2, 3]])
    d = f32([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 2],
             [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 0]])
    t_min = f32([0, 0, 0, 0, 0, 1e-4, 0, 1.5, 0])
    t_max = f32([np.inf, np.inf, np.inf, np.inf, 0.4, np.inf, np.inf, np.inf, np.inf])
    h = jax.tree.map(np.asarray, _ch(a, o, d, t_min, t_max))
    occ = np.asarray(_oc(a, o, d, t_min, t_max))
    # 0-2: parallel to the faces (in plane, between, in plane) never hit
    assert np.all(h.tri[:3] == -1) and not occ[:3].any()
    # 3: axis-aligned, t_max = inf hits z=0 at t=1; 4: |d|=2, t_max=0.4 < 0.5 misses
    assert h.tri[3] in (0, 1) and h.t[3] == pytest.approx(1.0, rel=1e-6)
    assert h.tri[4] == -1 and not occ[4]
    # 5, 6: origin on the z=0 quad; t_min (and t > 0 with t_min = 0) excludes it
    assert h.tri[5] in (2, 3) and h.t[5] == pytest.approx(1.0, rel=1e-5)
    if backend != "embree":  # Embree counts t == tnear as a hit (t >= t_min): documented caveat
        assert h.tri[6] in (2, 3)
    # 7: t_min = 1.5 skips the first quad (t=1), hits the second (t=2)
    assert h.tri[7] in (2, 3) and h.t[7] == pytest.approx(2.0, rel=1e-5)
    # 8: zero-length direction
    assert h.tri[8] == -1 and not occ[8]
    assert not np.any(np.isnan(h.t)) and not np.any(np.isnan(h.b1))


def test_accel_is_pytree_and_jit_arg(accels):
    a = accels["bvh"]
    leaves, tdef = jax.tree.flatten(a)
    assert len(leaves) == 4 and isinstance(jax.tree.unflatten(tdef, leaves), Accel)
    for b, acc in accels.items():
        assert isinstance(acc, Accel) and acc.kind == b
    h = _ch(accels["brute"], np.zeros((3, 3), np.float32), np.eye(3, dtype=np.float32),
            np.zeros(3, np.float32), np.full(3, np.inf, np.float32))
    assert isinstance(h, Hit) and h.tri.dtype == jnp.int32 and h.t.shape == (3,)


def test_bvh_tiny_and_cache(tmp_path, monkeypatch):
    from restirjax.accel.bvh_build import build_bvh, cache_dir, cached_build
    for n in (1, 2, 5, 37):
        b = build_bvh(np.random.default_rng(n).uniform(-1, 1, (n, 3, 3)))
        assert sorted(b["prim_id"].tolist()) == list(range(n))
        leaf = b["nodes_i"][:, 1] > 0
        assert b["nodes_i"][leaf, 1].max() <= 4 and b["nodes_i"][leaf, 1].sum() == n
    monkeypatch.setenv("RESTIRJAX_CACHE", str(tmp_path))
    tv = _two_quads()
    b1 = cached_build(tv, key="abc")
    assert list(cache_dir().glob("abc_*.npz"))
    b2 = cached_build(tv, key="abc")
    for k in ("nodes_f", "nodes_i", "prim_id", "tris"):
        np.testing.assert_array_equal(b1[k], b2[k])


@pytest.mark.slow
def test_bvh_compaction_levels_match_the_single_loop(accels, rays, mesh, monkeypatch):
    """Compaction on (forced here on a small batch) and off return bit-identical hits; the switch is an
    accel option, never the environment."""
    from restirjax.accel import bvh as bvh_mod

    monkeypatch.setenv("RESTIRJAX_BVH_COMPACT", "0")  # the retired switch: must have no effect
    assert bvh_mod.compaction_levels(1000) == [1000]
    assert bvh_mod.compaction_levels(1 << 21) == [1 << 21, 1 << 19, 1 << 17, 1 << 15, 1 << 13]
    assert bvh_mod.compaction_levels(1 << 21, AccelOptions(bvh_compact=False)) == [1 << 21]
    off = build_accel_from_tris(mesh, backend="bvh", use_cache=False, options=AccelOptions(bvh_compact=False))
    forced = build_accel_from_tris(mesh, backend="bvh", use_cache=False,
                                   options=AccelOptions(bvh_compact_min_batch=256, bvh_compact_min_lanes=64))
    assert not off.options.bvh_compact and forced.options.bvh_compact
    assert bvh_mod.compaction_levels(N_RAYS, off.options) == [N_RAYS]
    assert len(bvh_mod.compaction_levels(N_RAYS, forced.options)) >= 3
    ref_h = jax.tree.map(np.asarray, _ch(off, *rays))
    ref_o = np.asarray(_oc(off, *rays))
    for a in (forced, accels["bvh"]):
        h = jax.tree.map(np.asarray, _ch(a, *rays))
        o = np.asarray(_oc(a, *rays))
        for f in ("t", "tri", "b1", "b2"):
            assert np.array_equal(getattr(h, f), getattr(ref_h, f)), f
        assert np.array_equal(o, ref_o)


def test_backend_registry():
    assert BACKENDS == ("auto", "brute", "bvh", "embree", "pallas")
    assert set(BACKEND_REGISTRY) == {"brute", "bvh", "embree", "pallas"}
    for name, cls in BACKEND_REGISTRY.items():
        assert issubclass(cls, AccelBackend) and cls.name == name and get_backend(name) is cls
        for m in ("build", "closest_hit", "occluded", "available", "why_unavailable"):
            assert callable(getattr(cls, m)), (name, m)
    for name in ("brute", "bvh", "pallas"):  # pure JAX (pallas: interpret mode off the GPU): always available
        assert BACKEND_REGISTRY[name].available() and BACKEND_REGISTRY[name].why_unavailable() is None
    assert BACKEND_REGISTRY["embree"].available() == embree_mod.HAVE_EMBREE
    with pytest.raises(ValueError, match="unknown accel backend"):
        get_backend("optix")


def test_accel_info_records_the_options(mesh):
    import os
    auto_threads = max(1, min(2, len(os.sched_getaffinity(0))))
    keys = {"accel_backend", "accel.bvh_compact", "accel.embree_threads"}
    small = _scene(mesh[:20])
    info = accel_info(build_accel(small))
    assert set(info) == keys
    assert info == {"accel_backend": "brute", "accel.bvh_compact": True, "accel.embree_threads": auto_threads}
    a = build_accel(small, backend="bvh", options=AccelOptions(bvh_compact=False, embree_threads=3), use_cache=False)
    info = accel_info(a)
    assert info == {"accel_backend": "bvh", "accel.bvh_compact": False, "accel.embree_threads": 3}
    assert type(info["accel_backend"]) is str and type(info["accel.bvh_compact"]) is bool
    assert type(info["accel.embree_threads"]) is int
    # the backend may come from the options; auto is resolved in what is recorded
    a = build_accel(small, options=AccelOptions(backend="bvh", bvh_compact=False), use_cache=False)
    assert a.kind == "bvh" and a.options.backend == "bvh" and not a.options.bvh_compact
    assert build_accel(small, options=AccelOptions()).options.backend == "brute"
    with pytest.raises(ValueError, match="disagrees"):
        build_accel(small, backend="brute", options=AccelOptions(backend="bvh"))
    with pytest.raises(ValueError, match="embree_threads"):
        AccelOptions(embree_threads=-1)
    if embree_mod.HAVE_EMBREE:
        info = accel_info(build_accel(_scene(mesh), backend="embree", options=AccelOptions(embree_threads=1)))
        assert info == {"accel_backend": "embree", "accel.bvh_compact": True, "accel.embree_threads": 1}


def test_explicit_unavailable_backend_raises_with_the_fix(mesh, monkeypatch):
    monkeypatch.setattr(embree_mod, "HAVE_EMBREE", False)
    assert not BACKEND_REGISTRY["embree"].available()
    assert "pip install embreex" in BACKEND_REGISTRY["embree"].why_unavailable()
    for kw in ({"backend": "embree"}, {"options": AccelOptions(backend="embree")}):
        with pytest.raises(AccelUnavailableError, match=r"accel=embree: .*embreex.*pip install embreex.*accel=bvh"):
            build_accel(_scene(mesh), **kw)
    with pytest.raises(AccelUnavailableError, match="pip install embreex"):
        build_accel_from_tris(mesh, backend="embree")


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="auto picks Embree on CPU only")
def test_auto_warns_when_it_falls_back_to_the_jax_bvh(mesh, monkeypatch):
    import warnings

    big = _scene(mesh)
    if embree_mod.HAVE_EMBREE:
        with warnings.catch_warnings():
            warnings.simplefilter("error", AccelFallbackWarning)
            assert build_accel(big).kind == "embree"
    monkeypatch.setattr(embree_mod, "HAVE_EMBREE", False)
    with pytest.warns(AccelFallbackWarning, match=r"pure-JAX BVH.*slower"):
        a = build_accel(big, use_cache=False)
    assert a.kind == "bvh" and accel_info(a)["accel_backend"] == "bvh"
    with warnings.catch_warnings():  # tiny scenes use brute force: nothing to warn about
        warnings.simplefilter("error", AccelFallbackWarning)
        assert build_accel(_scene(mesh[:20])).kind == "brute"


def test_integrators_query_rays_only_through_rayquery():
    """Source check: integrators and ReSTIR stages trace rays only through ``restirjax.rayquery``, and
    ``restir`` never imports from ``integrators`` (geometry helpers live in ``restirjax.geometry``)."""
    import re
    from pathlib import Path

    import restirjax

    root = Path(restirjax.__file__).parent
    direct = re.compile(r"\b(closest_hit|occluded)\s*\(|from \.\.accel import|import restirjax\.accel")
    hits = []
    for sub in ("integrators", "restir"):
        for p in (root / sub).rglob("*.py"):
            for n, line in enumerate(p.read_text().splitlines(), 1):
                code = line.split("#")[0]
                if direct.search(code) or (sub == "restir" and "integrators" in code and "import" in code):
                    hits.append(f"{sub}/{p.name}:{n}: {line.strip()}")
    assert hits == [], hits
