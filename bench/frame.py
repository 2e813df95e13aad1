"""Frame-time benchmark of one integrator (vanilla, an RTXDI preset, or the path tracer at several b).

    python -m bench.frame [--scenes cornell_1al,sponza] [--res 256x256] [--frames 16] [--warmup 4]
                          [--sampler power] [--variant vanilla | pt | bdpt | restir_pt --bounces 1,4 [--compact]
                          [--knobs 'pt.di_secondary=pool;pt.cv.mode=rad'] [--features viscache] [--label name]]
                          [--backend auto] [--out bench_frame.md]

Prints a Markdown table: scene, variant, b (pt), backend, resolution, compile s, median ms/frame
(device-synchronised, after warm-up), ms per bounce (pt: ms/frame / (b + 1), the vertices shaded),
Mrays/s (camera + shadow + BSDF rays per frame / frame time), rays/px, shadow rays/px, rays/px at each
vertex x_1 / x_2 / … (pt), the MiB the frame state holds across frames (pool, caches, radiance cells), peak
device memory (where the backend reports it) and the device.  pt's b is
traced: the first b of a scene compiles the frame, the others reuse it (their compile s is one frame).
Defaults: 256x256 on the CPU, 1920x1080 on a GPU.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from .common import add_row, device_line, peak_mib, pt_vertex_rays, resolution, start_table, write


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="cornell_1al,cornell_32pl,sponza,bistro_interior_proxy")
    ap.add_argument("--res", default=None, help="WxH (default 256x256 on CPU, 1920x1080 on GPU)")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--warmup", type=int, default=4)
    ap.add_argument("--sampler", default="power")
    ap.add_argument("--variant", default="vanilla", help="vanilla, rtxdi_falcor, rtxdi_library, pt, bdpt, restir_pt")
    ap.add_argument("--bounces", default="1,4", help="pt / bdpt only: the b values (one compile: b is traced)")
    ap.add_argument("--compact", action="store_true", help="pt only: lane compaction (pt.compact)")
    ap.add_argument("--knobs", default="", help="pt-family variants (pt, bdpt, restir_pt): extra knobs 'key=value;key=value' (values parsed as YAML)")
    ap.add_argument("--features", default="", help="pt only: ladder features, e.g. viscache")
    ap.add_argument("--label", default="", help="the variant column's text (default: --variant)")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--assets", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    from restirjax.accel import build_accel
    from restirjax.knobs import configure
    from restirjax.render import RenderConfig, render
    from restirjax.scene import load_scene

    w, h = resolution(a.res)
    pt = a.variant in ("pt", "bdpt", "restir_pt")
    bdpt = a.variant in ("bdpt", "restir_pt")  # no per-vertex table; bdpt: no sampler knob
    bounces = [int(b) for b in a.bounces.split(",")] if pt else [None]
    lines = start_table([device_line(), ""], ["scene", "variant", "b", "sampler", "backend", "res", "build s",
                                              "compile s", "ms/frame", "ms/bounce", "Mrays/s", "rays/px",
                                              "shadow rays/px", "rays/px at x_1 / x_2 / …", "state MiB",
                                              "peak MiB"])
    for name in a.scenes.split(","):
        scene = load_scene(name, assets_dir=a.assets)
        t0 = time.perf_counter()
        accel = build_accel(scene, backend=a.backend)
        build_s = time.perf_counter() - t0
        for b in bounces:
            if pt:
                kv = {"pt.bounces": b, "pt.max_bounces": max(bounces)}
                if a.variant != "bdpt":  # bdpt's light pmf is always the power sampler's (no sampler knob)
                    kv["sampler"] = a.sampler
                if a.compact:
                    kv["pt.compact"] = True
                kv.update(parse_knobs(a.knobs))
                c = configure(a.variant, kv, w, h, 0, features=tuple(f for f in a.features.split(",") if f))
                cfg, params = c.cfg, c.params
            else:
                cfg, params = RenderConfig(variant=a.variant, sampler=a.sampler, width=w, height=h), None
            r = render(scene, cfg, a.frames, seed=0, warmup=a.warmup, accel=accel, params=params)
            rays_per_frame = r.stats["rays"] / a.frames
            mrays = rays_per_frame / (r.ms_per_frame * 1e-3) / 1e6
            smp = a.sampler if a.variant in ("vanilla", "pt") else cfg.samplers_needed[0]
            per = pt_vertex_rays(r.stats, b) if pt and not bdpt else "—"  # bdpt has no per-vertex table
            if a.variant == "restir_pt":  # restir_pt has none either: its shift failure rate instead
                per = f"shift fail {r.stats['rpt_shift_fail_pct']:.1f} % of {r.stats['rpt_shifts'] / a.frames / (w * h):.2f}/px, rc {r.stats['rpt_rc_pct']:.0f} %"
            per_bounce = r.ms_per_frame / (b + 1) if pt else r.ms_per_frame
            row = (f"| {scene.label} | {a.label or a.variant} | {b if pt else '—'} | {smp} | {accel.kind} | {w}x{h} | "
                   f"{build_s:.2f} | {r.compile_s:.2f} | {r.ms_per_frame:.2f} | {per_bounce:.2f} | {mrays:.2f} | "
                   f"{r.stats['rays_per_px']:.2f} | {r.stats['shadow_rays_per_px']:.2f} | {per} | "
                   f"{r.stats.get('state_mb', float('nan')):.1f} | {peak_mib()} |")
            add_row(lines, row)
            assert np.isfinite(r.image).all()
    write(lines, a.out)
    return 0


def parse_knobs(text: str) -> dict:
    """``'pt.di_secondary=pool;viscache.mode=cv_rr'`` -> a knob dict (each value parsed as YAML: 1, 0.5, true)."""
    import yaml

    out = {}
    for part in (p.strip() for p in text.split(";")):
        if not part:
            continue
        if "=" not in part:
            raise SystemExit(f"--knobs: {part!r} is not key=value")
        k, v = part.split("=", 1)
        out[k.strip()] = yaml.safe_load(v.strip())
    return out


if __name__ == "__main__":
    sys.exit(main())
