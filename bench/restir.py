"""ReSTIR frame and per-stage timing.

    python -m bench.restir [--scenes cornell_1al,sponza] [--variants rtxdi_falcor,rtxdi_library,restir_2d]
                           [--res 256x256] [--frames 8] [--warmup 8] [--out file.md]

A variant is a preset name with optional ``+switch`` suffixes: ``restir_3d+prepass`` (pool pre-pass
on), ``+pool_only``, ``+bitterli`` (RIS at insert), ``+cache`` (the visibility cache, skip mode, its
defaults), ``+cache_cv`` (the cache in cv_rr mode); ``vanilla`` gives the frame time of plain NEE
(power sampler, 1 spp per frame) for the "restir_3d <= 2x vanilla" comparison (``vanilla+cache``
works too).  The cache always runs with diagnostics off (the timing mode).  The ``pool MB`` column
is the cell pool's and hash table's device memory, ``vc MB`` the visibility cache table's;
``rays%`` is all shadow rays traced per visibility query, ``vc traced%`` the cache-eligible queries
traced (100 without a cache) — rays saved and ms are reported side by side, never one for the other.

Whole frames come from ``render`` (the one jitted ``frame``, median device-synchronised ms after
warm-up).  Stages are ``render.passes(cfg)`` — the same stages ``frame`` runs, in its order — each
jitted on its own at the warmed-up state and timed the same way: G-buffer, initial RIS (+ the cell
pool, + candidate visibility; vanilla: its NEE stage), temporal (+ boiling filter), spatial, final
shading.  Separate stage calls lose cross-stage fusion, so their sum can exceed the
fused frame; the split says where the time goes.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .common import add_row, device_line, resolution, start_table, write


def _t(fn, *a, repeats=5):
    jax.block_until_ready(fn(*a))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*a))
        ts.append(1e3 * (time.perf_counter() - t))
    return float(np.median(ts))


def stage_times(scene, accel, cfg, state, params, frame_idx, repeats):
    """ms of each stage of ``render.passes(cfg)``, each stage jitted on its own with the one stage
    signature, fed the previous stage's output (the fused frame runs the same stages in the same order)."""
    from restirjax.pipeline import FrameIn, FrameVars
    from restirjax.render import passes

    fin = FrameIn(scene=scene, accel=accel, state=state, params=params, frame=jnp.uint32(frame_idx))
    v = FrameVars.start(state)
    out = {}
    for name, stage in passes(cfg):
        fn = jax.jit(lambda fin, v, stage=stage: stage(cfg, fin, v))
        out[name] = _t(fn, fin, v, repeats=repeats)
        v = fn(fin, v)
    return out


CACHE_SWITCHES = {"cache": "skip", "cache_cv": "cv_rr"}


SWITCHES = {"prepass": dict(prepass=True), "pool_only": dict(fresh=False), "bitterli": dict(insert="bitterli_ris")}


def variant_config(spec: str, w: int, h: int):
    """RenderConfig of ``preset[+switch...]`` (see the module docstring)."""
    from restirjax.render import RenderConfig
    from restirjax.restir.config import PRESETS

    from restirjax.viscache.config import VisCacheStatic

    name, *flags = spec.split("+")
    vc = None
    for f in [f for f in flags if f in CACHE_SWITCHES]:
        vc = VisCacheStatic(mode=CACHE_SWITCHES[f], diagnostics=False)
    flags = [f for f in flags if f not in CACHE_SWITCHES]
    if name not in PRESETS:
        if flags:
            raise SystemExit(f"bench.restir: switches {flags} need a ReSTIR preset, not {name!r}")
        return RenderConfig(variant=name, sampler="power", width=w, height=h, viscache=vc)
    st = PRESETS[name][0]
    for f in flags:
        if f not in SWITCHES:
            raise SystemExit(f"bench.restir: unknown switch {f!r}; known: {sorted(SWITCHES) + sorted(CACHE_SWITCHES)}")
        st = dataclasses.replace(st, **SWITCHES[f])
    return RenderConfig(variant=name, width=w, height=h, restir=st, viscache=vc)


def pool_mb(state) -> float:
    leaves = jax.tree.leaves((state.pool, state.keys))
    return sum(x.size * x.dtype.itemsize for x in leaves) / 2**20


def vc_mb(state) -> float:
    return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state.viscache)) / 2**20


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="cornell_1al,sponza")
    ap.add_argument("--variants", default="rtxdi_falcor,rtxdi_library,restir_2d")
    ap.add_argument("--res", default=None)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    ap.add_argument("--accel", default="auto", help="ray-query backend (auto | brute | bvh | embree | ...)")
    a = ap.parse_args(argv)
    from restirjax.accel import build_accel
    from restirjax.render import frame, init_state, make_params, prepare, render
    from restirjax.scene import load_scene

    w, h = resolution(a.res)
    lines = start_table([device_line(f"{w}x{h}"), ""], ["scene", "variant", "frame ms", "gbuffer", "initial",
                                                        "temporal", "spatial", "shade", "viscache", "compile s",
                                                        "rays/px", "rays%", "vc traced%", "pool MB", "vc MB"])
    for name in a.scenes.split(","):
        base = load_scene(name)
        for v in a.variants.split(","):
            cfg = variant_config(v, w, h)
            scene = prepare(base, cfg)
            accel = build_accel(scene, backend=a.accel)
            params = make_params(0, cfg)
            r = render(scene, cfg, a.frames, seed=0, warmup=a.warmup, accel=accel, params=params)
            st, mb = {}, 0.0
            state = init_state(cfg, scene)
            for i in range(a.warmup):
                state, _, _ = frame(cfg, scene, accel, state, params, jnp.uint32(i))
            st = stage_times(scene, accel, cfg, state, params, a.warmup, a.repeats)
            mb, vmb = pool_mb(state), vc_mb(state)
            if "nee" in st:  # vanilla's one shading stage sits in the initial column
                st["initial"] = st.pop("nee")
            cell = lambda k: f"{st[k]:.2f}" if k in st else "—"  # noqa: E731
            row = (f"| {scene.label} | {v} | {r.ms_per_frame:.2f} | {cell('gbuffer')} | {cell('initial')} | "
                   f"{cell('temporal')} | {cell('spatial')} | {cell('shade')} | {cell('viscache')} | "
                   f"{r.compile_s:.1f} | {r.stats['rays_per_px']:.2f} | {r.stats['rays_traced_pct']:.1f} | "
                   f"{r.stats['vc_traced_pct']:.1f} | {mb:.0f} | {vmb:.0f} |")
            add_row(lines, row)
    write(lines, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
