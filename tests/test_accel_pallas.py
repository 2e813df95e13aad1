"""The Pallas traversal backend (``restirjax.accel.pallas``) in Pallas interpret mode on the CPU.

It must equal brute force: closest hit (t to float32 rounding, triangle id except exact ties),
occlusion identical, on random soups and on the shared-edge / vertex / grazing cases of test_accel.
Kernel variants (stack in registers or spilling to global scratch, vector or scalar fetches, the
leaf-loop threshold, wider programs) must all give the same hits.  Small batches keep interpret mode
fast; each jitted function is compiled once per accel / ray shape.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from restirjax.accel import (BACKEND_REGISTRY, BACKENDS, AccelOptions, accel_info, build_accel_from_tris, closest_hit,
                             occluded, resolve_backend)
from restirjax.accel import pallas as pallas_mod
from restirjax.accel.bvh_build import build_bvh

N_RAYS = 1024

_ch = jax.jit(closest_hit)
_oc = jax.jit(occluded)


@functools.lru_cache(maxsize=None)
def _fns(cfg):
    return (jax.jit(functools.partial(pallas_mod.closest_hit, cfg=cfg)),
            jax.jit(functools.partial(pallas_mod.occluded, cfg=cfg)))


def _mesh():
    rng = np.random.default_rng(1)
    c = rng.uniform(-1, 1, (400, 1, 3))
    tv = c + rng.normal(0, 0.08, (400, 3, 3))
    ico = trimesh.creation.icosphere(subdivisions=2, radius=1.4)
    return np.concatenate([tv, ico.vertices[ico.faces]]).astype(np.float32)


@pytest.fixture(scope="module")
def mesh():
    return _mesh()


@pytest.fixture(scope="module")
def rays():
    rng = np.random.default_rng(2)
    o = rng.uniform(-1.2, 1.2, (N_RAYS, 3)).astype(np.float32)
    d = rng.normal(size=(N_RAYS, 3)).astype(np.float32) * rng.uniform(0.3, 3.0, (N_RAYS, 1)).astype(np.float32)
    d[:30] = 0.0
    d[:30, np.arange(30) % 3] = np.where(np.arange(30) % 2, 1.0, -1.0)  # axis-aligned
    d[30:35] = 0.0  # zero-length
    t_min = np.where(rng.uniform(size=N_RAYS) < 0.3, rng.uniform(0, 0.3, N_RAYS), 0).astype(np.float32)
    t_max = np.where(rng.uniform(size=N_RAYS) < 0.5, np.inf, rng.uniform(0.2, 2.0, N_RAYS)).astype(np.float32)
    return o, d, t_min, t_max


@pytest.fixture(scope="module")
def accels(mesh):
    return {b: build_accel_from_tris(mesh, backend=b, use_cache=False) for b in ("brute", "pallas")}


@pytest.fixture(scope="module")
def brute_results(accels, rays):
    a = accels["brute"]
    return jax.tree.map(np.asarray, _ch(a, *rays)), np.asarray(_oc(a, *rays))


def _t_close(t, ref):
    # float32: 1e-6 relative, and an absolute floor for the cancellation in the triangle test's t at
    # t << |coordinates| (the same tri.intersect gives ~1e-9 different t eagerly and under jit)
    return np.abs(t - ref) <= 1e-6 * np.abs(ref) + 1e-8


def _assert_matches(h, occ, hb, ob, max_other=0.002):
    hit = hb.tri >= 0
    diff = h.tri != hb.tri
    both = hit & (h.tri >= 0)
    # a different triangle only at an exact tie (the same t: a shared edge or vertex)
    assert np.all(both[diff]), "a ray hit in one backend and missed in the other"
    assert np.all(_t_close(h.t[both], hb.t[both]))
    assert diff.sum() <= max(1, max_other * len(diff)), f"{diff.sum()} rays hit another triangle"
    same = both & ~diff
    assert np.all(np.abs(h.b1[same] - hb.b1[same]) < 1e-4) and np.all(np.abs(h.b2[same] - hb.b2[same]) < 1e-4)
    assert np.all(np.isinf(h.t[~hit])) and np.all(h.tri[~hit] == -1)
    assert np.all(h.b1[~hit] == 0) and np.all(h.b2[~hit] == 0)
    assert np.array_equal(occ, ob)
    assert np.array_equal(occ, h.tri >= 0)


def test_registered_and_auto_selection(mesh):
    assert "pallas" in BACKEND_REGISTRY and "pallas" in BACKENDS
    cls = BACKEND_REGISTRY["pallas"]
    assert cls.available() and cls.why_unavailable() is None
    a = build_accel_from_tris(mesh[:64], backend="pallas", use_cache=False)
    assert a.kind == "pallas" and accel_info(a)["accel_backend"] == "pallas"
    assert a.options.backend == "pallas"
    if jax.default_backend() == "cpu":  # auto never picks the interpret-mode kernel on a CPU
        assert resolve_backend("auto", use_bvh=True, warn=False) in ("embree", "bvh")
        assert not pallas_mod.on_nvidia_gpu()
    assert resolve_backend("auto", use_bvh=False) == "brute"


def test_auto_picks_pallas_on_nvidia_gpu(monkeypatch):
    import restirjax.accel as A

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(pallas_mod, "on_nvidia_gpu", lambda: True)
    assert resolve_backend("auto", use_bvh=True) == "pallas"  # the GPU default (AUTO_PALLAS)
    assert resolve_backend("auto", use_bvh=False) == "pallas"  # small scenes too: faster than brute force there
    monkeypatch.setattr(A, "AUTO_PALLAS", False)
    assert resolve_backend("auto", use_bvh=True) == "bvh"
    assert resolve_backend("auto", use_bvh=False) == "brute"
    monkeypatch.setattr(A, "AUTO_PALLAS", True)
    monkeypatch.setattr(pallas_mod, "on_nvidia_gpu", lambda: False)  # e.g. ROCm: the portable JAX BVH
    assert resolve_backend("auto", use_bvh=True) == "bvh"
    assert resolve_backend("auto", use_bvh=False) == "brute"
    assert resolve_backend("bvh") == "bvh"


def test_layout_matches_the_build(mesh):
    b = build_bvh(mesh)
    lay = pallas_mod.layout_from_build(b)
    nodes, refs = lay["nodes"], lay["nodes"][:, 12:14].view(np.int32)
    inner = b["nodes_i"][:, 1] == 0
    assert nodes.shape == (inner.sum(), 16) and lay["tris"].shape == (len(mesh), 12)
    np.testing.assert_array_equal(lay["tris"][:, :9], b["tris"])
    # every triangle is in exactly one leaf, leaves hold <= 4 triangles, inner refs are in range
    leaf = refs <= -2
    code = -2 - refs[leaf]
    first, cnt = code >> 3, code & 7
    assert cnt.min() >= 1 and cnt.max() <= 4
    covered = np.concatenate([np.arange(f, f + c) for f, c in zip(first, cnt)])
    assert sorted(covered.tolist()) == list(range(len(mesh)))
    assert refs[~leaf].min() >= 1 and refs[~leaf].max() < len(nodes)
    # children's boxes are the builder's (root: both child boxes of builder node 0)
    np.testing.assert_array_equal(nodes[0, [0, 2, 8]], b["nodes_f"][0, 0:3])
    np.testing.assert_array_equal(nodes[0, [5, 7, 11]], b["nodes_f"][0, 9:12])
    # a one-leaf tree gets a root whose two children are that leaf
    one = pallas_mod.layout_from_build(build_bvh(mesh[:3]))
    r = one["nodes"][:, 12:14].view(np.int32)
    assert one["nodes"].shape == (1, 16) and r[0, 0] == r[0, 1] == -2 - 3


def test_matches_brute(accels, rays, brute_results):
    h, occ = (jax.tree.map(np.asarray, f(accels["pallas"], *rays)) for f in (_ch, _oc))
    hb, ob = brute_results
    assert (hb.tri >= 0).sum() > 0.3 * N_RAYS  # the test sees plenty of hits
    assert not np.any(h.tri[30:35] >= 0), "zero-length directions must miss"
    _assert_matches(h, occ, hb, ob)
    o, d, t_min, t_max = rays
    hit = h.tri >= 0
    assert np.all((h.t[hit] > t_min[hit]) & (h.t[hit] < t_max[hit]))


_slow = pytest.mark.slow
VARIANTS = [
    # most of the stack in global scratch, vector fetches, the leaf loop at half the lanes, 2 steps a test
    pallas_mod.PallasConfig(k_reg=2, node_vec=True, tri_perm=False, leaf_frac=0.5, unroll=2),
    pytest.param(pallas_mod.PallasConfig(k_reg=32), marks=_slow),  # all of the stack in registers
    pytest.param(pallas_mod.PallasConfig(block=64, num_warps=2, k_reg=1), marks=_slow),
    # a lane-private queue of 4 rays a lane (barycentrics after the kernel), stack spilling
    pallas_mod.PallasConfig(rays_per_lane=4, k_reg=4),
    pytest.param(pallas_mod.PallasConfig(rays_per_lane=2, node_vec=True, leaf_frac=0.5, unroll=2), marks=_slow),
]


@pytest.mark.parametrize("cfg", VARIANTS, ids=["k2vec", "k32", "b64k1", "q4k4", "q2vec"])
def test_variants_give_the_same_hits(accels, rays, brute_results, cfg):
    ch, oc = _fns(cfg)
    h = jax.tree.map(np.asarray, ch(accels["pallas"], *rays))
    occ = np.asarray(oc(accels["pallas"], *rays))
    _assert_matches(h, occ, *brute_results)
    ref = jax.tree.map(np.asarray, _ch(accels["pallas"], *rays))
    for f in ("t", "tri"):  # identical arithmetic: bit-identical hits
        assert np.array_equal(getattr(h, f), getattr(ref, f)), f
    for f in ("b1", "b2"):  # the queue kernel's barycentrics come from tri.intersect after the kernel
        if cfg.rays_per_lane:
            np.testing.assert_allclose(getattr(h, f), getattr(ref, f), rtol=1e-5, atol=1e-6)
        else:
            assert np.array_equal(getattr(h, f), getattr(ref, f)), f


def _check_watertight(tv, o, d):
    n = len(o)
    args = (o, d, jnp.zeros(n), jnp.full(n, jnp.inf))
    a = build_accel_from_tris(tv, backend="pallas", use_cache=False)
    ab = build_accel_from_tris(tv, backend="brute", use_cache=False)
    h = jax.tree.map(np.asarray, _ch(a, *args))
    occ = np.asarray(_oc(a, *args))
    assert np.all(h.tri >= 0), f"{(h.tri < 0).sum()} of {n} rays escaped through an edge/vertex"
    assert np.all(occ)
    # rays aimed at edges and vertices: other triangles at the same t (ties) are expected
    _assert_matches(h, occ, jax.tree.map(np.asarray, _ch(ab, *args)), np.asarray(_oc(ab, *args)), max_other=1.0)
    return h


def _vertex_and_midpoint_rays(verts, edges, origins):
    targets = np.concatenate([verts, 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]])])
    o = np.concatenate([np.broadcast_to(np.asarray(c, np.float32), targets.shape) for c in origins])
    return o, (np.concatenate([targets] * len(origins)) - o).astype(np.float32)


def test_watertight_edges_and_vertices():
    """Rays from interior points of a sphere at every vertex and edge midpoint (t = 1), and at random
    points of random edges and at random vertices."""
    rng = np.random.default_rng(5)
    ico = trimesh.creation.icosphere(subdivisions=3)
    v, e = ico.vertices, ico.edges_unique
    o1, d1 = _vertex_and_midpoint_rays(v, e, ([0, 0, 0], [0.1, -0.2, 0.05]))
    n_e, n_v = 1024, 512
    ei = rng.integers(0, len(e), n_e)
    s = rng.uniform(0, 1, (n_e, 1))
    tgt = np.concatenate([v[e[ei, 0]] * (1 - s) + v[e[ei, 1]] * s, v[rng.integers(0, len(v), n_v)]])
    o2 = rng.uniform(-0.5, 0.5, (n_e + n_v, 3)).astype(np.float32)
    d2 = (tgt.astype(np.float32) - o2).astype(np.float32)
    h = _check_watertight(v[ico.faces].astype(np.float32), np.concatenate([o1, o2]), np.concatenate([d1, d2]))
    np.testing.assert_allclose(h.t[:len(o1)], 1.0, rtol=1e-5)


@pytest.mark.slow
def test_watertight_box_edges_and_vertices():
    box = trimesh.creation.box(extents=(2, 2, 2))
    o, d = _vertex_and_midpoint_rays(box.vertices, box.edges_unique,
                                     ([0, 0, 0], [0.1, -0.2, 0.05], [-0.3, 0.25, 0.3]))
    h = _check_watertight(box.vertices[box.faces].astype(np.float32), o, d)
    np.testing.assert_allclose(h.t, 1.0, rtol=1e-5)


def _two_quads():
    q = np.array([[[-1, -1, 0], [1, -1, 0], [1, 1, 0]], [[-1, -1, 0], [1, 1, 0], [-1, 1, 0]]], np.float32)
    return np.concatenate([q, q + np.array([0, 0, 1], np.float32)])  # z = 0 (tris 0, 1) and z = 1 (2, 3)


def test_grazing_parallel_tmin_tmax():
    a = build_accel_from_tris(_two_quads(), backend="pallas", use_cache=False)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    o = f32([[-5, 0.2, 0], [-5, 0.2, 0.5], [0, -5, 1], [0.3, 0.1, -1], [0.3, 0.1, -1],
             [0.3, 0.1, 0], [0.3, 0.1, 0], [0.3, 0.1, -1], [0.2, 0.2, 3], [0.0, 0.0, -1]])
    d = f32([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 2],
             [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 0], [0, 0, 1]])
    t_min = f32([0, 0, 0, 0, 0, 1e-4, 0, 1.5, 0, 0])
    t_max = f32([np.inf, np.inf, np.inf, np.inf, 0.4, np.inf, np.inf, np.inf, np.inf, np.inf])
    h = jax.tree.map(np.asarray, _ch(a, o, d, t_min, t_max))
    occ = np.asarray(_oc(a, o, d, t_min, t_max))
    assert np.all(h.tri[:3] == -1) and not occ[:3].any()  # in / between the planes, parallel: miss
    assert h.tri[3] in (0, 1) and h.t[3] == pytest.approx(1.0, rel=1e-6)
    assert h.tri[4] == -1 and not occ[4]  # |d| = 2, t_max = 0.4 < 0.5
    assert h.tri[5] in (2, 3) and h.t[5] == pytest.approx(1.0, rel=1e-5)  # t_min excludes the origin's quad
    assert h.tri[6] in (2, 3)  # t > 0 strictly
    assert h.tri[7] in (2, 3) and h.t[7] == pytest.approx(2.0, rel=1e-5)
    assert h.tri[8] == -1 and not occ[8]  # zero-length direction
    assert h.tri[9] in (0, 1) and h.t[9] == pytest.approx(1.0, rel=1e-6)  # through the shared diagonal
    assert np.array_equal(occ, h.tri >= 0)
    assert not np.any(np.isnan(h.t)) and not np.any(np.isnan(h.b1))
    ab = build_accel_from_tris(_two_quads(), backend="brute", use_cache=False)
    _assert_matches(h, occ, jax.tree.map(np.asarray, _ch(ab, o, d, t_min, t_max)),
                    np.asarray(_oc(ab, o, d, t_min, t_max)))


@pytest.mark.slow
@pytest.mark.parametrize("n_tris,n", [(3, 37), (50, 1), (50, 100)])
def test_tiny_scenes_and_odd_batches(mesh, n_tris, n):
    """A one-leaf tree, and ray counts that are not a multiple of the program's block."""
    rng = np.random.default_rng(7)
    for tv in (mesh[:n_tris],):
        o = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        d = (tv[rng.integers(0, len(tv), n)].mean(1) - o).astype(np.float32)
        args = (o, d, np.zeros(n, np.float32), np.full(n, np.inf, np.float32))
        a = build_accel_from_tris(tv, backend="pallas", use_cache=False)
        ab = build_accel_from_tris(tv, backend="brute", use_cache=False)
        h = jax.tree.map(np.asarray, _ch(a, *args))
        assert h.t.shape == (n,) and h.tri.dtype == np.int32
        _assert_matches(h, np.asarray(_oc(a, *args)), jax.tree.map(np.asarray, _ch(ab, *args)),
                        np.asarray(_oc(ab, *args)))


def test_lowers_for_triton_without_a_gpu(accels, rays, monkeypatch):
    """The kernel lowers to Triton IR for CUDA (no GPU needed; compiling the IR needs one)."""
    pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
    from jax._src.pallas.triton import pallas_call_registration as reg

    class _Info:
        compute_capability = "90"

    monkeypatch.setattr(reg.gpu_info_lib, "get_gpu_info", lambda *a, **k: _Info())
    args = (accels["pallas"],) + tuple(jnp.asarray(x[:256]) for x in rays)
    for cfg in (pallas_mod.DEFAULT_CONFIG, pallas_mod.PallasConfig(k_reg=2, node_vec=True, tri_perm=False, unroll=2),
                pallas_mod.PallasConfig(rays_per_lane=8, k_reg=4, node_vec=True)):
        for any_hit in (False, True):
            f = jax.jit(lambda *a, c=cfg, h=any_hit: pallas_mod._traverse(*a, any_hit=h, cfg=c, interpret=False))
            text = f.trace(*args).lower(lowering_platforms=("cuda",)).as_text()
            assert "__gpu$xla.gpu.triton" in text


def test_options_recorded(mesh):
    a = build_accel_from_tris(mesh[:64], backend="pallas", use_cache=False, options=AccelOptions(bvh_compact=False))
    assert a.options.backend == "pallas" and not a.options.bvh_compact
