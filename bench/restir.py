"""ReSTIR frame and per-stage timing.

    python -m bench.restir [--scenes cornell_1al,sponza] [--variants rtxdi_falcor,rtxdi_library,restir_2d]
                           [--res 256x256] [--frames 8] [--warmup 8] [--bounces 1,4] [--out file.md]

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

The path tracer: variants ``pt``, ``pt+cache`` and ``pt+cache_cv`` (the visibility cache as above, with
``pt.vis_secondary=readwrite``: answered and recorded at every path vertex), ``+pool`` (the restir_3d cell pool at
secondary vertices) and ``+r3d`` (restir_3d's DI at x_1), combinable, power sampler, one row per b of
``--bounces``.  b (``pt.bounces``) is traced and ``pt.max_bounces`` is the largest b, so the first b of a
(scene, variant) compiles the frame and the others reuse it (their compile s is one frame), as in
``bench.frame``.  pt rows go to a second table (the ReSTIR table above keeps its columns): b, frame ms,
ms/bounce (frame ms / (b + 1), the vertices shaded), the stages gbuffer, x_1 DI (every other stage of the
frame, summed: the pool fill of ``+pool``, the ReSTIR passes of ``+r3d``), pt (every vertex's NEE, BSDF
sampling and the bounce loop) and viscache (the cache's update, cache variants only), compile s, rays/px,
rays/px at each vertex x_1 / x_2 / … (shadow + BSDF rays; the camera ray is the rest of rays/px), rays%,
vc traced%, vc MB and peak MiB (the device's peak memory in use so far in this process, so it never falls
from one row to the next; ``—`` where the backend reports none, as on the CPU).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .common import add_row, device_line, peak_mib, pt_vertex_rays, resolution, start_table, write


def _t(fn, *a, repeats=5):
    jax.block_until_ready(fn(*a))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*a))
        ts.append(1e3 * (time.perf_counter() - t))
    return float(np.median(ts))


_STAGE_FNS: dict = {}


def stage_times(scene, accel, cfg, state, params, frame_idx, repeats):
    """ms of each stage of ``render.passes(cfg)``, each stage jitted on its own with the one stage
    signature, fed the previous stage's output (the fused frame runs the same stages in the same order)."""
    from restirjax.pipeline import FrameIn, FrameVars
    from restirjax.render import passes

    fin = FrameIn(scene=scene, accel=accel, state=state, params=params, frame=jnp.uint32(frame_idx))
    v = FrameVars.start(state)
    out = {}
    for name, stage in passes(cfg):
        fn = _STAGE_FNS.get((cfg, name))
        if fn is None:  # one jitted function per (config, stage): a pt bounce sweep compiles each stage once
            fn = _STAGE_FNS[cfg, name] = jax.jit(lambda fin, v, stage=stage: stage(cfg, fin, v))
        out[name] = _t(fn, fin, v, repeats=repeats)
        v = fn(fin, v)
    return out


CACHE_SWITCHES = {"cache": "skip", "cache_cv": "cv_rr"}
PT_DI_SWITCHES = {"pool": {"pt.di_secondary": "pool"}, "r3d": {"pt.di_primary": "restir_3d"}}
PT_STAGE_COLUMNS = ("gbuffer", "pt", "viscache")  # any other stage of a pt frame is x_1's DI (pool fill, ReSTIR)


def is_pt(spec: str) -> bool:
    return spec.split("+")[0] == "pt"


def pt_config(spec: str, w: int, h: int, b: int, max_bounces: int):
    """``(RenderConfig, Params)`` of ``pt[+pool][+r3d][+cache | +cache_cv]`` at b bounces, ``pt.max_bounces =
    max_bounces`` (the same static config for every b of a sweep: one compile).  ``+pool``: the restir_3d cell
    pool at secondary vertices (pt.di_secondary = pool); ``+r3d``: restir_3d's DI at x_1 (pt.di_primary)."""
    from restirjax.knobs import configure

    flags = spec.split("+")[1:]
    cache = [f for f in flags if f in CACHE_SWITCHES]
    if len(cache) > 1 or any(f not in CACHE_SWITCHES and f not in PT_DI_SWITCHES for f in flags) \
            or len(set(flags)) < len(flags):
        raise SystemExit(f"bench.restir: pt takes {sorted(PT_DI_SWITCHES)} and at most one of "
                         f"{sorted(CACHE_SWITCHES)}, each once, not {flags}")
    knobs = {"sampler": "power", "pt.bounces": b, "pt.max_bounces": max_bounces}
    for f in flags:
        knobs.update(PT_DI_SWITCHES.get(f, {}))
    if cache:
        knobs.update({"viscache.mode": CACHE_SWITCHES[cache[0]], "viscache.diagnostics": False,
                      "pt.vis_secondary": "readwrite"})
    c = configure("pt", knobs, w, h, 0, features=("viscache",) if cache else ())
    return c.cfg, c.params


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


def pt_rows(lines, a, w, h, variants, after_table: bool) -> None:
    """The pt table: one row per (scene, variant, b) (see the module docstring)."""
    from restirjax.accel import build_accel
    from restirjax.render import frame, init_state, prepare, render
    from restirjax.scene import load_scene

    bounces = [int(b) for b in a.bounces.split(",")]
    header = ["scene", "variant", "b", "frame ms", "ms/bounce", "gbuffer", "x_1 DI", "pt", "viscache", "compile s",
              "rays/px",
              "rays/px at x_1 / x_2 / …", "rays%", "vc traced%", "vc MB", "peak MiB"]
    lines += start_table([""] if after_table else [], header)
    for name in a.scenes.split(","):
        base = load_scene(name)
        for v in variants:
            accel = None
            for b in bounces:
                cfg, params = pt_config(v, w, h, b, max(bounces))
                scene = prepare(base, cfg)
                accel = accel if accel is not None else build_accel(scene, backend=a.accel)
                r = render(scene, cfg, a.frames, seed=0, warmup=a.warmup, accel=accel, params=params)
                state = init_state(cfg, scene)
                for i in range(a.warmup):
                    state, _, _ = frame(cfg, scene, accel, state, params, jnp.uint32(i))
                st = stage_times(scene, accel, cfg, state, params, a.warmup, a.repeats)
                di = [k for k in st if k not in PT_STAGE_COLUMNS]  # x_1's DI stages: every other stage, summed
                if di:
                    st["x_1 DI"] = sum(st[k] for k in di)
                cell = lambda k: f"{st[k]:.2f}" if k in st else "—"  # noqa: E731
                row = (f"| {scene.label} | {v} | {b} | {r.ms_per_frame:.2f} | {r.ms_per_frame / (b + 1):.2f} | "
                       f"{cell('gbuffer')} | {cell('x_1 DI')} | {cell('pt')} | {cell('viscache')} | {r.compile_s:.2f} | "
                       f"{r.stats['rays_per_px']:.2f} | {pt_vertex_rays(r.stats, b)} | "
                       f"{r.stats['rays_traced_pct']:.1f} | {r.stats['vc_traced_pct']:.1f} | {vc_mb(state):.0f} | "
                       f"{peak_mib()} |")
                add_row(lines, row)
                assert np.isfinite(r.image).all()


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
    ap.add_argument("--bounces", default="1,4", help="pt variants only: the b values (one compile: b is traced)")
    a = ap.parse_args(argv)
    from restirjax.accel import build_accel
    from restirjax.render import frame, init_state, make_params, prepare, render
    from restirjax.scene import load_scene

    w, h = resolution(a.res)
    pt_variants = [v for v in a.variants.split(",") if is_pt(v)]
    variants = [v for v in a.variants.split(",") if not is_pt(v)]
    lines = [device_line(f"{w}x{h}"), ""]
    if variants:
        start_table(lines, ["scene", "variant", "frame ms", "gbuffer", "initial", "temporal", "spatial", "shade",
                            "viscache", "compile s", "rays/px", "rays%", "vc traced%", "pool MB", "vc MB"])
    else:  # pt only: its table follows the device line
        print("\n".join(lines), flush=True)
    for name in a.scenes.split(",") if variants else ():
        base = load_scene(name)
        for v in variants:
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
    if pt_variants:
        pt_rows(lines, a, w, h, pt_variants, bool(variants))
    write(lines, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
