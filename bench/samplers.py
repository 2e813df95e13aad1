"""Light-sampler benchmark: ns per sample and per pmf evaluation, at 10, 10^3 and 10^5 lights.

    python -m bench.samplers [--lights 10,1000,100000] [--n 262144] [--repeats 5] [--out file.md]

Lights are random one-sided emissive triangles in a 100 m box; shading points are random points in
the box with random normals.  Times are device-synchronised medians after one warm-up call.
"""
from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .common import add_row, device_line, start_table, write


def random_light_scene(n_lights: int, seed: int = 0):
    from restirjax.scene.scene import CameraSpec, Material, make_scene
    rng = np.random.default_rng(seed)
    c = rng.uniform(-50, 50, (n_lights, 3))
    a = rng.normal(size=(n_lights, 3))
    b = rng.normal(size=(n_lights, 3))
    verts = np.concatenate([c, c + 0.2 * a, c + 0.2 * b])
    k = np.arange(n_lights)
    faces = np.stack([k, k + n_lights, k + 2 * n_lights], 1)
    mats = [Material(emission=(1.0, 1.0, 1.0)), Material(emission=(5.0, 2.0, 1.0))]
    fm = (rng.random(n_lights) < 0.5).astype(int)
    return make_scene(verts, faces, fm, mats, CameraSpec(origin=(0, 0, -80), target=(0, 0, 0)),
                      name=f"random_{n_lights}")


def _time(fn, *args, repeats):
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lights", default="10,1000,100000")
    ap.add_argument("--n", type=int, default=1 << 18)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--samplers", default="uniform,power,pdf_mipmap,light_bvh")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    from restirjax.lights.samplers import light_pmf, prepare_scene, sample_light

    lines = start_table([device_line(f"{a.n} queries"), ""], ["lights", "sampler", "build s", "ns/sample", "ns/pmf"])
    sample = jax.jit(sample_light, static_argnums=0)
    pmf = jax.jit(light_pmf, static_argnums=0)
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.uniform(-50, 50, (a.n, 3)), jnp.float32)
    nn = rng.normal(size=(a.n, 3))
    nn = jnp.asarray(nn / np.linalg.norm(nn, axis=1, keepdims=True), jnp.float32)
    u = jnp.asarray(rng.random(a.n), jnp.float32)
    for n_lights in (int(v) for v in a.lights.split(",")):
        base = random_light_scene(n_lights)
        for kind in a.samplers.split(","):
            t0 = time.perf_counter()
            sc = prepare_scene(base, kind)
            build = time.perf_counter() - t0
            ts = _time(sample, kind, sc, x, nn, u, repeats=a.repeats)
            idx, _ = sample(kind, sc, x, nn, u)
            tp = _time(pmf, kind, sc, x, nn, idx, repeats=a.repeats)
            row = f"| {n_lights} | {kind} | {build:.2f} | {1e9 * ts / a.n:.1f} | {1e9 * tp / a.n:.1f} |"
            add_row(lines, row)
    write(lines, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
