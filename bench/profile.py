"""Where a frame's time goes: the top device kernels of one integrator's frame, from a ``jax.profiler`` trace.

    python -m bench.profile [--scene sponza] [--variants vanilla,restir_3d,rtxdi_falcor,pt] [--bounces 4]
                            [--res 1920x1080] [--frames 8] [--warmup 4] [--top 12] [--backend auto]
                            [--trace-dir DIR] [--out profile.md]

For each variant: compile, warm up, then trace ``--frames`` back-to-back frames (``jax.profiler.trace`` with a
Perfetto trace) and sum the complete events of the device's streams by kernel name (on a GPU the CUDA kernels
XLA and Pallas launched; on the CPU the XLA thunks of the host threads, a coarser view).  The table gives each
top kernel's ms per frame and its share of the traced device time, and the traced device ms per frame beside
the wall-clock ms per frame of the same frames (device-synchronised; the difference is launch gaps and host
work).  Kernel names are XLA's fusion names (``loop_gather_fusion.3``, ``triton_...`` for Pallas kernels):
a name that recurs is one kernel launched many times (a loop body).
"""
from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import sys
import tempfile
import time

from .common import add_row, device_line, resolution, start_table, write

def _events(trace_dir: str):
    """(process name by pid, complete events) of the newest Perfetto trace under ``trace_dir``."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True), key=os.path.getmtime)
    if not files:
        raise SystemExit(f"bench.profile: no Perfetto trace under {trace_dir} (jax.profiler wrote none)")
    with gzip.open(files[-1], "rt") as f:
        data = json.load(f)
    evs = data["traceEvents"] if isinstance(data, dict) else data
    names = {e["pid"]: e.get("args", {}).get("name", "") for e in evs if e.get("ph") == "M" and
             e.get("name") == "process_name"}
    return names, [e for e in evs if e.get("ph") == "X" and "dur" in e]


def kernel_table(trace_dir: str, gpu: bool):
    """{kernel name: (total us, calls)} over the device streams (GPU) or every XLA op event (CPU)."""
    names, evs = _events(trace_dir)
    tot = collections.defaultdict(lambda: [0.0, 0])
    for e in evs:
        proc = names.get(e["pid"], "")
        if gpu:
            if "/device:GPU" not in proc:
                continue
        else:
            nm = e.get("name", "")
            if not any(h in proc for h in ("/host:CPU", "Host")) or nm.startswith("$") or "PjitFunction" in nm \
                    or "Execute" in nm or "::" in nm:  # the host's dispatch wrappers, not XLA ops
                continue
        t = tot[e["name"]]
        t[0] += float(e["dur"])
        t[1] += 1
    return tot


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="sponza")
    ap.add_argument("--variants", default="vanilla,restir_3d,rtxdi_falcor,pt")
    ap.add_argument("--bounces", type=int, default=4, help="pt's b")
    ap.add_argument("--res", default=None, help="WxH (default 256x256 on CPU, 1920x1080 on GPU)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=4)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--assets", default=None)
    ap.add_argument("--trace-dir", default=None, help="keep the traces here (default: a temporary directory)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from restirjax.accel import build_accel
    from restirjax.knobs import configure
    from restirjax.render import frame, init_state, prepare
    from restirjax.scene import load_scene

    gpu = jax.default_backend() == "gpu"
    w, h = resolution(a.res)
    scene0 = load_scene(a.scene, assets_dir=a.assets)
    lines = [device_line(f"{w}x{h}, {a.scene}, {a.frames} traced frames"), ""]
    for variant in a.variants.split(","):
        kv = {"pt.bounces": a.bounces, "pt.max_bounces": a.bounces} if variant == "pt" else {}
        c = configure(variant, kv, w, h, 0)
        cfg, params = c.cfg, c.params
        scene = prepare(scene0, cfg)
        accel = build_accel(scene, backend=a.backend)
        state = init_state(cfg, scene)
        t0 = time.perf_counter()
        state, L, _ = frame(cfg, scene, accel, state, params, jnp.uint32(0))
        jax.block_until_ready(L)
        compile_s = time.perf_counter() - t0
        for i in range(1, 1 + a.warmup):
            state, L, _ = frame(cfg, scene, accel, state, params, jnp.uint32(i))
        jax.block_until_ready((state, L))
        tdir = a.trace_dir and os.path.join(a.trace_dir, variant)
        tmp = None if tdir else tempfile.TemporaryDirectory()
        tdir = tdir or tmp.name
        t1 = time.perf_counter()
        with jax.profiler.trace(tdir, create_perfetto_trace=True):
            for i in range(a.frames):
                state, L, _ = frame(cfg, scene, accel, state, params, jnp.uint32(1 + a.warmup + i))
            jax.block_until_ready((state, L))
        wall_ms = 1e3 * (time.perf_counter() - t1) / a.frames
        tot = kernel_table(tdir, gpu)
        if tmp is not None:
            tmp.cleanup()
        dev_us = sum(t for t, _n in tot.values())
        first = len(lines)
        lines += [f"### {variant}" + (f" b={a.bounces}" if variant == "pt" else ""), "",
                  f"compile + first frame {compile_s:.1f} s; traced {'device' if gpu else 'XLA-op'} time "
                  f"{dev_us / 1e3 / a.frames:.2f} ms/frame; wall {wall_ms:.2f} ms/frame (under the profiler)", ""]
        lines = start_table(lines, ["kernel", "ms/frame", "% of traced", "launches/frame"])
        for name, (us, n) in sorted(tot.items(), key=lambda kv: -kv[1][0])[:a.top]:
            add_row(lines, f"| `{name[:90]}` | {us / 1e3 / a.frames:.3f} | {100 * us / max(dev_us, 1e-9):.1f} | "
                           f"{n / a.frames:.0f} |")
        lines.append("")
        print("\n".join(lines[first:]), flush=True)
    write(lines, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
