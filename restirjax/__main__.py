"""Command line: ``python -m restirjax render scene=cornell_1al spp=64 out=cornell.exr``.

Renders with the vanilla integrator (or ``variant=`` a ReSTIR preset), writes the EXR and a PNG preview next to it, ensures the cached
reference and prints every metric against it together with the cost (ms/frame, rays).

Exit codes: 0 ok; 1 non-finite pixels in the render or a rejected reference; 2 a bad key or value
(one line naming the key, the value and the allowed range).

Keys (``key=value``): scene, spp, out, variant (vanilla | rtxdi_falcor | rtxdi_library | restir_2d |
restir_3d | pt (its default b = 4 bounces, scored against the pt reference of that b); ReSTIR variants warm up 16 frames unless warmup= says otherwise), width, height (default 64; ``res=N`` sets both), sampler
(uniform|power|light_bvh|pdf_mipmap), seed, warmup, reference_spp (default 4096), reference_sampler
(default power: one reference serves every sampler), assets (default $RESTIRJAX_ASSETS),
results (default ./results), flip (1|0).
"""
from __future__ import annotations

import logging
import re
import sys
import time
from pathlib import Path

DEFAULTS = {"scene": "cornell_1al", "variant": "vanilla", "spp": "64", "out": "render.exr", "width": None, "height": None,
            "res": "64", "sampler": "power", "seed": "0", "warmup": None, "reference_spp": "4096", "reference_sampler": "power",
            "assets": None, "results": "results", "flip": "1"}


EXIT_CONFIG = 2  # a bad key or value: one line naming the key, the value and the allowed range


def _fail(msg: str):
    print(f"error: {msg}", file=sys.stderr)
    raise SystemExit(EXIT_CONFIG)


def _parse(argv):
    kv = dict(DEFAULTS)
    for a in argv:
        if "=" not in a:
            _fail(f"expected key=value, got {a!r}; keys: {', '.join(DEFAULTS)}")
        k, v = a.split("=", 1)
        if k not in DEFAULTS:
            _fail(f"unknown key {k!r}; keys: {', '.join(DEFAULTS)}")
        kv[k] = v
    return kv


def _int(kv, k, lo, hi):
    s = kv[k]
    if s is None or not re.fullmatch(r"[0-9]+", str(s)):
        _fail(f"{k}={s!r} is not allowed: an integer in [{lo}, {hi}]")
    v = int(s)
    if not lo <= v <= hi:
        _fail(f"{k}={v} is not allowed: an integer in [{lo}, {hi}]")
    return v


def _choice(kv, k, allowed):
    if kv[k] not in allowed:
        _fail(f"{k}={kv[k]!r} is not allowed: one of {list(allowed)}")
    return kv[k]


def render_main(argv) -> int:
    from .lights.samplers import SAMPLERS
    from .render import MAX_RESOLUTION, VARIANTS

    kv = _parse(argv)
    res = _int(kv, "res", 1, MAX_RESOLUTION)
    width = _int(kv, "width", 1, MAX_RESOLUTION) if kv["width"] else res
    height = _int(kv, "height", 1, MAX_RESOLUTION) if kv["height"] else res
    spp = _int(kv, "spp", 1, 1 << 20)
    seed = _int(kv, "seed", 0, 2**32 - 1)
    _choice(kv, "variant", VARIANTS)
    _choice(kv, "sampler", SAMPLERS)
    _choice(kv, "reference_sampler", SAMPLERS)
    _choice(kv, "flip", ("0", "1"))
    warmup = _int(kv, "warmup", 0, 1 << 20) if kv["warmup"] is not None else (0 if kv["variant"] == "vanilla" else 16)
    ref_spp = _int(kv, "reference_spp", 1, 1 << 24)
    out = Path(kv["out"])
    if out.suffix.lower() != ".exr" or not out.stem:
        _fail(f"out={kv['out']!r} is not allowed: a path ending in .exr (the PNG preview is written beside it)")

    from tqdm import tqdm

    from .io import write_exr, write_png
    from .metrics import compute_metrics
    from .reference import InvalidReference, ensure_reference
    from .render import ConfigError, RenderConfig, make_params, render
    from .scene import SceneError, load_scene

    try:
        scene = load_scene(kv["scene"], assets_dir=kv["assets"])
        cfg = RenderConfig(variant=kv["variant"], sampler=kv["sampler"], width=width, height=height)
    except (SceneError, ConfigError) as e:
        _fail(str(e))
    from .accel import build_accel
    accel = build_accel(scene)
    print(f"scene {scene.label}: {scene.features.n_tris} triangles, {scene.features.n_lights} lights, "
          f"accel={accel.kind}, {width}x{height}, variant={cfg.variant}, sampler={cfg.sampler}")
    t0 = time.perf_counter()
    with tqdm(total=ref_spp, desc="reference", unit="spp", leave=False, file=sys.stderr) as bar:
        try:
            # pt (and bdpt) are scored against the converged pt image at their own b (default: pt.bounces)
            integ, b = (("pt", int(make_params(seed, cfg).pt.bounces)) if cfg.variant in ("pt", "bdpt")
                        else ("vanilla", 0))  # bdpt: pt's reference at its b
            ref, _, ref_path = ensure_reference(scene, width, height, spp=ref_spp, sampler=kv["reference_sampler"],
                                                results_dir=kv["results"], progress=bar, accel=accel,
                                                integrator=integ, bounces=b)
        except InvalidReference as e:
            raise SystemExit(f"error: {e}") from None
    print(f"reference: {ref_path} ({time.perf_counter() - t0:.1f} s)")
    with tqdm(total=spp, desc="render", unit="spp", leave=False, file=sys.stderr) as bar:
        r = render(scene, cfg, spp, seed=seed, warmup=warmup, accel=accel, progress=bar)
    write_exr(out, r.image)
    write_png(out.with_suffix(".png"), r.image, exposure=float(scene.exposure))
    m = compute_metrics(r.image, ref, exposure=float(scene.exposure), flip=kv["flip"] != "0")
    print(f"wrote {out} and {out.with_suffix('.png')}")
    print(f"{'metric':<20} value")
    rows = [("err%", m["err_pct"]), ("art5", m["art5"]), ("rmse", m["rmse"]), ("relmse", m["relmse"]),
            ("psnr [dB]", m["psnr"]), ("flip", m["flip"]), ("ms/frame (median)", r.ms_per_frame),
            ("compile+1st frame s", r.compile_s), ("rays_traced_pct", r.stats["rays_traced_pct"]),
            ("shadow_rays_per_px", r.stats["shadow_rays_per_px"]), ("rays_per_px", r.stats["rays_per_px"]),
            ("Mrays/s", r.stats["rays"] / max(sum(r.frame_ms), 1e-9) / 1e3), ("nonfinite", r.stats["nonfinite"])]
    for k, v in rows:
        print(f"{k:<20} {v:.4f}")
    return 1 if r.stats["nonfinite"] else 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if argv[0] == "render":
        return render_main(argv[1:])
    raise SystemExit(f"error: unknown command {argv[0]!r}; commands: render")


if __name__ == "__main__":
    sys.exit(main())
