"""ReSTIR frame and per-stage timing.

    python -m bench.restir [--scenes cornell_1al,sponza] [--variants rtxdi_falcor,rtxdi_library,restir_2d]
                           [--res 256x256] [--frames 8] [--warmup 8] [--out file.md]

A variant is a preset name with optional ``+switch`` suffixes: ``restir_3d+prepass`` (pool pre-pass
on), ``+pool_only``, ``+bitterli`` (RIS at insert); ``vanilla`` gives the frame time of plain NEE
(power sampler, 1 spp per frame) for the "restir_3d <= 2x vanilla" comparison.  The ``pool MB``
column is the cell pool's and hash table's device memory.

Whole frames come from ``render`` (the one jitted ``frame``, median device-synchronised ms after
warm-up).  Stages are jitted one by one at the warmed-up state and timed the same way: G-buffer,
initial RIS (+ pool merge for restir_2d, + candidate visibility), temporal (+ boiling filter),
spatial, final shading.  Separate stage calls lose cross-stage fusion, so their sum can exceed the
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
    """ms of each stage of ``restirjax.integrators.rtxdi.frame_rtxdi``, each stage jitted on its own."""
    from restirjax.integrators import rtxdi
    from restirjax.integrators.gbuffer import camera_at, primary
    from restirjax.restir.bridge import surface_of
    from restirjax.restir.reuse import spatial

    st, H, W = cfg.restir, cfg.height, cfg.width
    f = jnp.uint32(frame_idx)

    @jax.jit
    def g_stage(scene, accel, params, f):
        return primary(scene, accel, H, W, params.seed, f, camera_at(scene, f, params.camera_orbit))

    g = g_stage(scene, accel, params, f)
    s = surface_of(g)

    @jax.jit
    def init_stage(scene, accel, state, params, s, f):
        cam = camera_at(scene, f, params.camera_orbit)
        return rtxdi.initial_stage(st, scene, accel, state, params.restir, s, f, H, W, params.seed, cam)[0]

    r = init_stage(scene, accel, state, params, s, f)

    @jax.jit
    def temporal_stage(scene, accel, state, params, r, s, f):
        return rtxdi.temporal_stage(st, scene, accel, state, params, params.restir, r, s, f, H, W)[0]

    @jax.jit
    def spatial_stage(scene, accel, params, r, s, f):
        return spatial(scene, accel, st, params.restir, r, s, W, H, params.seed, f)[0]

    @jax.jit
    def shade_stage(scene, accel, r, s, Le):
        return rtxdi.shade(scene, accel, s, r, Le)[0]

    out = {"gbuffer": _t(g_stage, scene, accel, params, f, repeats=repeats),
           "initial": _t(init_stage, scene, accel, state, params, s, f, repeats=repeats)}
    if st.temporal:
        out["temporal"] = _t(temporal_stage, scene, accel, state, params, r, s, f, repeats=repeats)
    if st.spatial:
        out["spatial"] = _t(spatial_stage, scene, accel, params, r, s, f, repeats=repeats)
    out["shade"] = _t(shade_stage, scene, accel, r, s, g.Le, repeats=repeats)
    return out


SWITCHES = {"prepass": dict(prepass=True), "pool_only": dict(fresh=False), "bitterli": dict(insert="bitterli_ris")}


def variant_config(spec: str, w: int, h: int):
    """RenderConfig of ``preset[+switch...]`` (see the module docstring)."""
    from restirjax.render import RenderConfig
    from restirjax.restir.config import PRESETS

    name, *flags = spec.split("+")
    if name not in PRESETS:
        if flags:
            raise SystemExit(f"bench.restir: switches {flags} need a ReSTIR preset, not {name!r}")
        return RenderConfig(variant=name, sampler="power", width=w, height=h)
    st = PRESETS[name][0]
    for f in flags:
        if f not in SWITCHES:
            raise SystemExit(f"bench.restir: unknown switch {f!r}; known: {sorted(SWITCHES)}")
        st = dataclasses.replace(st, **SWITCHES[f])
    return RenderConfig(variant=name, width=w, height=h, restir=st)


def pool_mb(state) -> float:
    leaves = jax.tree.leaves({k: state[k] for k in ("pool", "keys") if k in state})
    return sum(x.size * x.dtype.itemsize for x in leaves) / 2**20


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="cornell_1al,sponza")
    ap.add_argument("--variants", default="rtxdi_falcor,rtxdi_library,restir_2d")
    ap.add_argument("--res", default=None)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    from restirjax.accel import build_accel
    from restirjax.render import frame, init_state, make_params, prepare, render
    from restirjax.scene import load_scene

    w, h = resolution(a.res)
    lines = start_table([device_line(f"{w}x{h}"), ""], ["scene", "variant", "frame ms", "gbuffer", "initial",
                                                        "temporal", "spatial", "shade", "compile s", "rays/px",
                                                        "pool MB"])
    for name in a.scenes.split(","):
        base = load_scene(name)
        for v in a.variants.split(","):
            cfg = variant_config(v, w, h)
            scene = prepare(base, cfg)
            accel = build_accel(scene)
            params = make_params(0, cfg)
            r = render(scene, cfg, a.frames, seed=0, warmup=a.warmup, accel=accel, params=params)
            st, mb = {}, 0.0
            if cfg.restir is not None:
                state = init_state(cfg, scene)
                for i in range(a.warmup):
                    state, _, _ = frame(cfg, scene, accel, state, params, jnp.uint32(i))
                st = stage_times(scene, accel, cfg, state, params, a.warmup, a.repeats)
                mb = pool_mb(state)
            cell = lambda k: f"{st[k]:.2f}" if k in st else "—"  # noqa: E731
            row = (f"| {scene.label} | {v} | {r.ms_per_frame:.2f} | {cell('gbuffer')} | {cell('initial')} | "
                   f"{cell('temporal')} | {cell('spatial')} | {cell('shade')} | {r.compile_s:.1f} | "
                   f"{r.stats['rays_per_px']:.2f} | {mb:.0f} |")
            add_row(lines, row)
    write(lines, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
