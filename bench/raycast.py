"""Ray-cast throughput of the accel backends (Mrays/s), as a Markdown table.

    python -m bench.raycast [--backends brute bvh embree pallas] [--scenes ...] [--n-rays N] [--out file.md]
                            [--calls K] [--pallas-configs NAME:key=value,...] [--check N]

Per scene and backend: closest hit and occlusion, for coherent primary rays (a square grid of camera
rays) and incoherent random rays (origins uniform in the bounds, directions uniform on the sphere;
occlusion rays end at 0.5 x scene diagonal).  Each timing is the median of ``--repeats`` jitted calls
after a warm-up, synchronised with ``block_until_ready``; ``--calls K`` times K back-to-back calls per
sample (one synchronisation), so a GPU's ~0.5 ms dispatch and sync is amortised.  For Embree it also
times embreex called directly (one serial ``run`` on the same numpy rays) and prints jit / direct.
``--pallas-configs`` adds rows for Pallas kernel variants (``PallasConfig`` fields, e.g.
``k4:k_reg=4,node_vec=1``); ``--check N`` compares every row's hits on N rays of each set (every
(batch / N)-th ray) with the JAX BVH's (without compaction; triangle and occlusion mismatches, largest relative t
difference).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from restirjax.accel import AccelOptions, build_accel, closest_hit, get_backend, occluded, resolve_embree_threads
from restirjax.accel import embree as embree_mod
from restirjax.accel import pallas as pallas_mod
from restirjax.scene.scene import CameraSpec, Material, make_scene

ROOT = Path(__file__).resolve().parents[1]
ASSETS = Path(os.environ.get("RESTIRJAX_ASSETS", ROOT.parent / "shared" / "assets"))
BRUTE_MAX_TRIS = 5000  # brute force beyond this is pointless


def _scene_from_tris(tv, name, cam):
    tv = np.asarray(tv, np.float64).reshape(-1, 3, 3)
    faces = np.arange(tv.shape[0] * 3).reshape(-1, 3)
    return make_scene(tv.reshape(-1, 3), faces, np.zeros(len(faces), int), [Material()], cam, name=name)


def _cornell_inline():
    # a 30-triangle box (5 walls, 2 boxes as 6 quads... kept tiny): walls of [0, 1]^3 open at z = 1
    q = lambda a, b, c, d: [[a, b, c], [a, c, d]]  # noqa: E731
    p = np.array
    w = []
    w += q(p([0, 0, 0]), p([1, 0, 0]), p([1, 0, 1]), p([0, 0, 1]))  # floor
    w += q(p([0, 1, 0]), p([0, 1, 1]), p([1, 1, 1]), p([1, 1, 0]))  # ceiling
    w += q(p([0, 0, 0]), p([0, 1, 0]), p([1, 1, 0]), p([1, 0, 0]))  # back
    w += q(p([0, 0, 0]), p([0, 0, 1]), p([0, 1, 1]), p([0, 1, 0]))  # left
    w += q(p([1, 0, 0]), p([1, 1, 0]), p([1, 1, 1]), p([1, 0, 1]))  # right
    import trimesh
    for c, e in (((0.3, 0.3, 0.35), (0.3, 0.6, 0.3)), ((0.7, 0.15, 0.6), (0.3, 0.3, 0.3))):
        b = trimesh.creation.box(extents=e)
        b.apply_translation(c)
        w += list(b.vertices[b.faces])
    return _scene_from_tris(np.array(w), "cornell_inline", CameraSpec(origin=(0.5, 0.5, 2.4), target=(0.5, 0.5, 0)))


def _sponza_trimesh():
    import trimesh
    m = trimesh.load(str(ASSETS / "sponza" / "Sponza_LowPoly.gltf"), force="mesh")
    lo, hi = m.bounds
    c = 0.5 * (lo + hi)
    return _scene_from_tris(m.vertices[m.faces], "sponza", CameraSpec(origin=(lo[0] + 0.1 * (hi - lo)[0], c[1], c[2]),
                                                                  target=tuple(c)))


def load(name):
    try:
        from restirjax.scene.registry import load_scene
        return load_scene(name, assets_dir=str(ASSETS))
    except ImportError:
        return _cornell_inline() if name.startswith("cornell") else _sponza_trimesh()


def procedural_1m():
    """~1M triangles: a 3x2x2 grid of perturbed icospheres (81920 triangles each)."""
    import trimesh
    ico = trimesh.creation.icosphere(subdivisions=6)
    v0, f0 = ico.vertices, ico.faces
    rng = np.random.default_rng(0)
    tris = []
    for i in range(3):
        for j in range(2):
            for k in range(2):
                ph = rng.uniform(0, 2 * np.pi, 3)
                bump = 1 + 0.08 * (np.sin(7 * v0[:, 0] + ph[0]) * np.sin(9 * v0[:, 1] + ph[1])
                                   * np.sin(5 * v0[:, 2] + ph[2]))
                v = v0 * bump[:, None] * 0.9 + np.array([2.0 * i, 2.0 * j, 2.0 * k])
                tris.append(v[f0])
    tv = np.concatenate(tris)
    return _scene_from_tris(tv, "procedural_1m", CameraSpec(origin=(2.0, 1.0, 9.0), target=(2.0, 1.0, 1.0)))


def primary_rays(scene, n):
    r = int(np.sqrt(n))
    cam = jax.tree.map(np.asarray, scene.camera)
    u = (np.arange(r) + 0.5) / r * 2 - 1
    x, y = np.meshgrid(u, -u)
    d = (cam.forward[None] + (x.reshape(-1, 1) * cam.right[None] + y.reshape(-1, 1) * cam.up[None]) * cam.tan_half_fov)
    o = np.broadcast_to(cam.origin, d.shape)
    m = len(d)
    return (o.astype(np.float32), d.astype(np.float32), np.zeros(m, np.float32), np.full(m, np.inf, np.float32))


def random_rays(scene, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(scene.bounds_lo), np.asarray(scene.bounds_hi)
    o = rng.uniform(lo, hi, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    eps = float(scene.scale) * 1e-5
    return (o.astype(np.float32), d.astype(np.float32), np.full(n, eps, np.float32),
            np.full(n, 0.5 * float(scene.scale), np.float32))


def _time(fn, repeats, calls=1):
    """Median seconds per call of ``fn`` over ``repeats`` samples of ``calls`` back-to-back calls."""
    jax.block_until_ready(fn())  # warm-up (compile)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            r = fn()
        jax.block_until_ready(r)
        ts.append((time.perf_counter() - t) / calls)
    return statistics.median(ts)


def _pallas_config(spec):
    """``NAME:key=value,...`` -> (NAME, PallasConfig)."""
    name, _, kv = spec.partition(":")
    fields = {f.name: f.type for f in dataclasses.fields(pallas_mod.PallasConfig)}
    kw = {}
    for item in filter(None, kv.split(",")):
        k, _, v = item.partition("=")
        if k not in fields:
            raise SystemExit(f"--pallas-configs: unknown PallasConfig field {k!r} (fields: {sorted(fields)})")
        d = getattr(pallas_mod.DEFAULT_CONFIG, k)
        kw[k] = bool(int(v)) if isinstance(d, bool) else type(d)(v)
    return name, dataclasses.replace(pallas_mod.DEFAULT_CONFIG, **kw)


def _check(ref, got, n):
    """Mismatches of ``got`` against ``ref`` ((Hit, occluded) pairs) on n rays spread evenly over the batch."""
    step = max(1, np.asarray(ref[1]).shape[0] // max(n, 1))
    sub = lambda x: np.asarray(x)[::step][:n]  # noqa: E731
    (hr, orf), (hg, og) = [(jax.tree.map(sub, h), sub(o)) for h, o in (ref, got)]
    both = (hr.tri >= 0) & (hg.tri >= 0)
    diff = hr.tri != hg.tri
    # a different triangle at the same t (to float32 rounding) is a tie (shared edge / vertex)
    tie = diff & both & (np.abs(hr.t - hg.t) <= 1e-6 * np.abs(hr.t) + 1e-7)
    rel = np.abs(hr.t - hg.t)[both & ~diff] / np.maximum(np.abs(hr.t[both & ~diff]), 1e-30)
    return dict(tri=int(diff.sum()), tri_not_tie=int((diff & ~tie).sum()), occ=int((orf != og).sum()),
                rel_t=float(rel.max()) if rel.size else 0.0)


_ch = jax.jit(closest_hit)
_oc = jax.jit(occluded)


@functools.lru_cache(maxsize=None)
def _pallas_fns(cfg):
    return (jax.jit(functools.partial(pallas_mod.closest_hit, cfg=cfg)),
            jax.jit(functools.partial(pallas_mod.occluded, cfg=cfg)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", nargs="+", default=["brute", "bvh", "embree"])
    ap.add_argument("--scenes", nargs="+", default=["cornell_1al", "sponza", "procedural_1m"])
    ap.add_argument("--n-rays", type=int, default=1 << 16)
    ap.add_argument("--n-rays-bvh", type=int, default=None, help="ray count for the JAX BVH (default: n-rays)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compact", default=None, metavar="MIN_BATCH,FACTOR,MIN_LANES",
                    help="JAX BVH ray compaction (AccelOptions.bvh_compact*; 0 as MIN_BATCH turns it off)")
    ap.add_argument("--embree-threads", type=int, default=0, help="Embree query threads (0: min(2, cores))")
    ap.add_argument("--calls", type=int, default=1, help="back-to-back jitted calls per timed sample")
    ap.add_argument("--pallas-configs", nargs="*", default=[], metavar="NAME:key=value,...",
                    help="extra rows: Pallas kernel variants (PallasConfig fields)")
    ap.add_argument("--check", type=int, default=0, metavar="N",
                    help="compare each row's hits with the JAX BVH's on N rays of each set, spread over the batch")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    variants = [(b, b, None) for b in a.backends]
    variants += [(f"pallas[{nm}]", "pallas", cfg) for nm, cfg in map(_pallas_config, a.pallas_configs)]
    opts = AccelOptions(embree_threads=a.embree_threads)
    if a.compact:
        mb, fac, ml = (int(x) for x in a.compact.split(","))
        opts = AccelOptions(bvh_compact=mb > 0, embree_threads=a.embree_threads, bvh_compact_min_batch=max(mb, 1),
                            bvh_compact_factor=fac, bvh_compact_min_lanes=ml)
        print(f"bvh compaction: min batch {mb or 'off'}, factor {fac}, min lanes {ml}", flush=True)
    threads = resolve_embree_threads(opts.embree_threads)

    lines = [f"device: `{jax.devices()[0].device_kind}` ({jax.default_backend()}), jax {jax.__version__}, "
             f"{os.cpu_count()} CPU cores; rays per batch: {a.n_rays}"
             + (f"; {a.calls} back-to-back calls per timed sample" if a.calls > 1 else "")
             + (f" (JAX BVH: {a.n_rays_bvh})" if a.n_rays_bvh else "")
             + "; Mrays/s, median of repeats; build s: BVH from the disk cache when present", "",
             "| scene | tris | backend | build s | primary closest | primary occluded | random closest | random occluded |",
             "|---|---:|---|---:|---:|---:|---:|---:|"]
    direct = ["", f"Embree inside jit (pure_callback, {threads} threads) vs embreex called directly (one serial `run`), Mrays/s:", "",
              "| scene | rays | query | direct | in jit | jit / direct |", "|---|---|---|---:|---:|---:|"]
    checks = ["", f"Hits against the JAX BVH on {a.check} rays of each set (every (batch / {a.check})-th ray) (tri: other triangle; "
              "not tie: other triangle at another t; occ: occlusion differs; rel t: largest relative t "
              "difference where the triangle is the same):", "",
              "| scene | backend | rays | tri | not tie | occ | rel t |", "|---|---|---|---:|---:|---:|---:|"]
    for sname in a.scenes:
        t = time.perf_counter()
        scene = procedural_1m() if sname == "procedural_1m" else load(sname)
        print(f"[{sname}] loaded {scene.features.n_tris} tris in {time.perf_counter() - t:.1f}s", file=sys.stderr)
        ray_sets = (("primary", primary_rays(scene, a.n_rays)), ("random", random_rays(scene, a.n_rays)))
        refs = {}
        if a.check:  # the reference: the JAX BVH without compaction (same hits, much faster to compile)
            ref_acc = build_accel(scene, backend="bvh", options=dataclasses.replace(opts, bvh_compact=False))
            for kind, rays in ray_sets:
                rj = tuple(jnp.asarray(x) for x in rays)
                refs[kind] = (_ch(ref_acc, *rj), _oc(ref_acc, *rj))
        accs = {}
        for label, b, cfg in variants:
            if b == "brute" and scene.features.n_tris > BRUTE_MAX_TRIS:
                lines.append(f"| {scene.label} | {scene.features.n_tris} | brute | – | – | – | – | – |")
                continue
            if not get_backend(b).available():
                print(f"[{sname}] skipped: {get_backend(b).why_unavailable()}", file=sys.stderr)
                continue
            t = time.perf_counter()
            if b not in accs:
                accs[b] = build_accel(scene, backend=b, options=opts)
                jax.block_until_ready(accs[b])
            acc = accs[b]
            tb = time.perf_counter() - t
            n = a.n_rays_bvh if (b == "bvh" and a.n_rays_bvh) else a.n_rays
            fns = _pallas_fns(cfg) if cfg is not None else (_ch, _oc)
            row = []
            try:
                for kind, rays in ((k, r if n == a.n_rays else (primary_rays(scene, n) if k == "primary"
                                                                 else random_rays(scene, n))) for k, r in ray_sets):
                    rj = tuple(jnp.asarray(x) for x in rays)
                    m = rj[0].shape[0]
                    if a.check and kind in refs and m == refs[kind][1].shape[0]:
                        c = _check(refs[kind], (fns[0](acc, *rj), fns[1](acc, *rj)), a.check)
                        checks.append(f"| {scene.label} | {label} | {kind} | {c['tri']} | {c['tri_not_tie']} | "
                                      f"{c['occ']} | {c['rel_t']:.2e} |")
                        print(f"[{sname}] {label} {kind} check: {c}", file=sys.stderr)
                    for q, f in (("closest", fns[0]), ("occluded", fns[1])):
                        dt = _time(lambda: f(acc, *rj), a.repeats, a.calls)
                        row.append(m / dt / 1e6)
                    if b == "embree":
                        sc = embree_mod.scene_of(acc.embree_id)
                        o, d, t0, t1 = (np.ascontiguousarray(x) for x in rays)
                        oo = np.ascontiguousarray(o + t0[:, None] * d)
                        dist = np.ascontiguousarray(t1 - t0)
                        if q == "closest":
                            g = lambda: sc.run(oo, d, dists=dist, output=1)  # noqa: E731
                        else:
                            g = lambda: sc.run(oo, d, dists=dist, query="OCCLUDED")  # noqa: E731
                        dd = m / _time(g, a.repeats) / 1e6
                        direct.append(f"| {scene.label} | {kind} | {q} | {dd:.2f} | {row[-1]:.2f} | {row[-1] / dd:.2f}x |")
                        print(f"[{sname}] {label} {kind} {q}: {row[-1]:.3f} Mrays/s", file=sys.stderr)
            except Exception as e:  # noqa: BLE001 - one failing variant must not lose the others' rows
                print(f"[{sname}] {label} FAILED: {type(e).__name__}: {str(e)[:2000]}", file=sys.stderr)
                row += [float("nan")] * (4 - len(row))
            lines.append(f"| {scene.label} | {scene.features.n_tris} | {label} | {tb:.2f} | "
                         + " | ".join(f"{x:.3f}" if x < 1 else f"{x:.2f}" for x in row) + " |")
            print(lines[-1], file=sys.stderr, flush=True)  # a row as soon as it is measured
    text = "\n".join(lines + (direct if "embree" in a.backends else []) + (checks if a.check else [])) + "\n"
    print(text)
    if a.out:
        Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
