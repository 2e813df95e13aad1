"""Frame-time benchmark of the vanilla integrator.

    python -m bench.frame [--scenes cornell_1al,sponza] [--res 256x256] [--frames 16] [--warmup 4]
                          [--sampler power] [--backend auto] [--out bench_frame.md]

Prints a Markdown table: scene, backend, resolution, compile s, median ms/frame (device-synchronised,
after warm-up), Mrays/s (camera + shadow + BSDF rays per frame / frame time), rays/px, and the device.
Defaults: 256x256 on the CPU, 1920x1080 on a GPU.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from .common import add_row, device_line, resolution, start_table, write


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="cornell_1al,cornell_32pl,sponza,bistro_interior_proxy")
    ap.add_argument("--res", default=None, help="WxH (default 256x256 on CPU, 1920x1080 on GPU)")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--warmup", type=int, default=4)
    ap.add_argument("--sampler", default="power")
    ap.add_argument("--variant", default="vanilla", help="vanilla, rtxdi_falcor, rtxdi_library")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--assets", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    from restirjax.accel import build_accel
    from restirjax.render import RenderConfig, render
    from restirjax.scene import load_scene

    w, h = resolution(a.res)
    lines = start_table([device_line(), ""], ["scene", "variant", "sampler", "backend", "res", "build s",
                                              "compile s", "ms/frame", "Mrays/s", "rays/px", "shadow rays/px"])
    for name in a.scenes.split(","):
        scene = load_scene(name, assets_dir=a.assets)
        t0 = time.perf_counter()
        accel = build_accel(scene, backend=a.backend)
        build_s = time.perf_counter() - t0
        cfg = RenderConfig(variant=a.variant, sampler=a.sampler, width=w, height=h)
        r = render(scene, cfg, a.frames, seed=0, warmup=a.warmup, accel=accel)
        rays_per_frame = r.stats["rays"] / a.frames
        mrays = rays_per_frame / (r.ms_per_frame * 1e-3) / 1e6
        smp = a.sampler if a.variant == "vanilla" else cfg.samplers_needed[0]
        row = (f"| {scene.label} | {a.variant} | {smp} | {accel.kind} | {w}x{h} | {build_s:.2f} | {r.compile_s:.2f} | "
               f"{r.ms_per_frame:.2f} | {mrays:.2f} | {r.stats['rays_per_px']:.2f} | "
               f"{r.stats['shadow_rays_per_px']:.2f} |")
        add_row(lines, row)
        assert np.isfinite(r.image).all()
    write(lines, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
