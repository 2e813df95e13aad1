"""CPU: restirjax ``vanilla`` against Mitsuba 3 on the same Cornell box, samples/s measured in one run (issue 13).

    python -m bench.cpu_mitsuba [--scene cornell_1al] [--res 256x256] [--frames 16] [--warmup 4] [--rounds 3]
                                [--mitsuba-python /tmp/mi_venv/bin/python] [--mi-variant llvm_ad_rgb]
                                [--backend auto] [--out file.md]

The scene's triangles come from restirjax's own loader (``load_scene``) and are written as one OBJ per
material (a temp dir); Mitsuba gets the same camera (pinhole, same origin / direction / vertical fov,
box pixel filter), the same diffuse albedos and the same one-sided area light, and its ``path``
integrator with ``max_depth=2``: camera ray, one emitter sample (shadow ray) and one BSDF sample
(MIS-weighted emission), i.e. direct lighting with 3 rays per sample, as ``vanilla`` does.  Both render
1 spp per pass (Mitsuba: ``mi.render(spp=1, seed=i)`` then a sync; restirjax: ``render.render``, one jitted
frame per spp, device-synchronised), timed after warm-up; samples/s = pixels / median pass time.

Mitsuba runs in a worker subprocess (``--mitsuba-python``, default ``$MITSUBA_PYTHON`` or this
interpreter if it can import mitsuba): it is never a dependency of this project; install it into a
scratch venv (``python3.12 -m venv /tmp/mi_venv && /tmp/mi_venv/bin/pip install mitsuba``).  The
worker loads and warms up once, then the rounds alternate Mitsuba / restirjax (``--rounds``), so
both see the same machine load; each round's ratio is printed, the summary takes the medians.  The
per-channel means of the two images (same spp) are printed as a check that the scenes agree.
Without a usable Mitsuba the script says so and times restirjax only.

Results: ``bench/RESULTS.md`` ("CPU: restirjax vs Mitsuba 3").  On a machine shared with other jobs,
read the same-round ratios, not the absolute figures.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

# Mitsuba worker: reads a JSON scene spec on the first line, then one command per line
# ("render N" -> N timed 1-spp passes; "mean N" -> mean image of N spp; "quit"); answers one JSON line each.
_WORKER = r'''
import json, sys, time
spec = json.loads(sys.stdin.readline())
import mitsuba as mi
import drjit as dr
try:
    mi.set_variant(spec["variant"])
except Exception as e:  # noqa: BLE001
    print(json.dumps({"error": f"variant {spec['variant']}: {e}"}), flush=True)
    sys.exit(0)
T = mi.ScalarTransform4f
shapes = {}
for i, m in enumerate(spec["meshes"]):
    sh = {"type": "obj", "filename": m["obj"], "face_normals": True,
          "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": m["albedo"]}}}
    if m.get("emission"):
        sh["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": m["emission"]}}
    shapes[f"mesh{i}"] = sh
c = spec["camera"]
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "path", "max_depth": 2},
    "sensor": {"type": "perspective", "fov": c["vfov"], "fov_axis": "y",
               "to_world": T().look_at(origin=c["origin"], target=c["target"], up=c["up"]),
               "sampler": {"type": "independent", "sample_count": 1},
               "film": {"type": "hdrfilm", "width": spec["width"], "height": spec["height"],
                        "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
    **shapes})
def one(seed, spp=1):
    img = mi.render(scene, spp=spp, seed=seed)
    dr.eval(img)
    dr.sync_thread()
    return img
t0 = time.perf_counter()
one(0)
compile_s = time.perf_counter() - t0
for i in range(spec["warmup"]):
    one(1 + i)
seed = 1000
print(json.dumps({"ok": True, "version": mi.__version__, "variant": mi.variant(), "compile_s": compile_s,
                  "threads": dr.thread_count() if hasattr(dr, "thread_count") else None}), flush=True)
for line in sys.stdin:
    cmd, n, spp = (line.split() + ["0", "1"])[:3]
    n, spp = int(n), int(spp)
    if cmd == "render":
        ts = []
        for _ in range(n):
            t = time.perf_counter()
            one(seed, spp)
            ts.append(1e3 * (time.perf_counter() - t))
            seed += 1
        print(json.dumps({"ms": ts}), flush=True)
    elif cmd == "mean":
        import numpy as np
        img = np.asarray(one(seed, spp=n))
        seed += 1
        print(json.dumps({"mean": [float(v) for v in img.reshape(-1, img.shape[-1])[:, :3].mean(0)]}), flush=True)
    else:
        break
'''


def export_scene(scene, out_dir: str) -> list[dict]:
    """One OBJ per material of ``scene`` (its triangles as loaded), with the material's albedo / emission."""
    tv = np.asarray(scene.tri_verts, np.float64)
    mat = np.asarray(scene.tri_mat)
    alb = np.asarray(scene.mat_albedo, np.float64)
    emi = np.asarray(scene.mat_emission, np.float64)
    meshes = []
    for m in np.unique(mat):
        tris = tv[mat == m]
        path = os.path.join(out_dir, f"mat{int(m)}.obj")
        with open(path, "w") as f:
            for v in tris.reshape(-1, 3):
                f.write(f"v {v[0]:.9g} {v[1]:.9g} {v[2]:.9g}\n")
            for k in range(len(tris)):
                f.write(f"f {3 * k + 1} {3 * k + 2} {3 * k + 3}\n")
        e = emi[m]
        meshes.append({"obj": path, "albedo": [float(x) for x in alb[m]],
                       "emission": [float(x) for x in e] if np.any(e > 0) else None, "n_tris": int(len(tris))})
    return meshes


def find_mitsuba_python(arg: str | None) -> tuple[str | None, str]:
    """The interpreter that can import mitsuba, and why none could be used."""
    cands = [arg] if arg else [os.environ.get("MITSUBA_PYTHON"), sys.executable, "/tmp/mi_venv/bin/python"]
    why = []
    for py in cands:
        if not py:
            continue
        if not shutil.which(py) and not os.path.exists(py):
            why.append(f"{py}: not found")
            continue
        r = subprocess.run([py, "-c", "import mitsuba"], capture_output=True, text=True)
        if r.returncode == 0:
            return py, ""
        why.append(f"{py}: cannot import mitsuba")
    return None, "; ".join(why) or "no interpreter given"


def find_libllvm() -> str | None:
    """A libLLVM for Dr.Jit's LLVM backend: ``$DRJIT_LIBLLVM_PATH``, else the newest system one (Dr.Jit 3.9's
    kernels need LLVM >= 16 or so: with Debian 12's default LLVM 14 the first render dies in instruction
    selection; ``apt-get install libllvm19`` gives one)."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    import glob
    import re

    found = []
    for pat in ("/usr/lib/x86_64-linux-gnu/libLLVM*.so*", "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib64/libLLVM*.so*"):
        for f in glob.glob(pat):
            m = re.search(r"LLVM-?(\d+)", os.path.basename(f)) or re.search(r"llvm-(\d+)", f)
            if m:
                found.append((int(m.group(1)), f))
    return max(found)[1] if found else None


class MitsubaWorker:
    def __init__(self, python: str, spec: dict):
        env = dict(os.environ)
        lib = find_libllvm()
        if lib:
            env["DRJIT_LIBLLVM_PATH"] = lib
        self.libllvm = lib
        self.p = subprocess.Popen([python, "-c", _WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True, bufsize=1, env=env)
        self.info = self._ask(json.dumps(spec))

    def _ask(self, line: str) -> dict:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()
        out = self.p.stdout.readline()
        if not out:
            raise RuntimeError("mitsuba worker exited")
        return json.loads(out)

    def render_ms(self, n: int, spp: int = 1) -> list[float]:
        return self._ask(f"render {n} {spp}")["ms"]

    def mean(self, spp: int) -> list[float]:
        return self._ask(f"mean {spp}")["mean"]

    def close(self):
        try:
            self.p.stdin.write("quit\n")
            self.p.stdin.flush()
        except OSError:
            pass
        self.p.wait(timeout=60)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cornell_1al")
    ap.add_argument("--res", default="256x256")
    ap.add_argument("--frames", type=int, default=16, help="timed 1-spp passes per round and renderer")
    ap.add_argument("--warmup", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--mitsuba-python", default=None)
    ap.add_argument("--mi-variant", default="llvm_ad_rgb", help="llvm_ad_rgb (falls back to scalar_rgb)")
    ap.add_argument("--backend", default="auto", help="restirjax accel backend")
    ap.add_argument("--mi-spp", type=int, default=16,
                    help="also time Mitsuba at this many spp per pass (its throughput mode; 0: no)")
    ap.add_argument("--brute-impls", default="chunked,fused",
                    help="brute-force lowerings to time (restirjax.accel.brute._IMPL), e.g. before,after")
    ap.add_argument("--check-spp", type=int, default=16, help="spp of the mean-image check (0: none)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)

    import jax

    from restirjax.accel import build_accel
    from restirjax.render import RenderConfig, render
    from restirjax.scene import load_scene

    from .common import device_line

    w, h = (int(v) for v in a.res.lower().split("x"))
    n_px = w * h
    scene = load_scene(a.scene)
    accel = build_accel(scene, backend=a.backend)
    cfg = RenderConfig(variant="vanilla", sampler="power", width=w, height=h)
    cam = scene.camera
    org = np.asarray(cam.origin, np.float64)
    spec_cam = {"origin": org.tolist(), "target": (org + np.asarray(cam.forward, np.float64)).tolist(),
                "up": np.asarray(cam.up, np.float64).tolist(),
                "vfov": float(np.degrees(2 * np.arctan(float(cam.tan_half_fov))))}

    lines = [device_line(f"{os.cpu_count()} CPU cores"), ""]
    tmp = tempfile.mkdtemp(prefix="cpu_mitsuba_")
    worker = None
    py, why = find_mitsuba_python(a.mitsuba_python)
    if py is None:
        lines.append(f"Mitsuba 3 not usable ({why}): restirjax only.")
    else:
        spec = {"meshes": export_scene(scene, tmp), "camera": spec_cam, "width": w, "height": h,
                "warmup": a.warmup, "variant": a.mi_variant}
        for variant in dict.fromkeys([a.mi_variant, "scalar_rgb"]):
            spec["variant"] = variant
            worker = MitsubaWorker(py, spec)
            if worker.info.get("ok"):
                break
            lines.append(f"Mitsuba {variant}: {worker.info.get('error')}")
            worker.close()
            worker = None
        if worker is not None:
            i = worker.info
            lines.append(f"Mitsuba {i['version']} `{i['variant']}` ({py}, libLLVM {worker.libllvm}), path max_depth=2, "
                         f"{sum(m['n_tris'] for m in spec['meshes'])} triangles; first render (JIT) {i['compile_s']:.2f} s")
    print("\n".join(lines), flush=True)

    import restirjax.accel.brute as brute

    impls = [x for x in a.brute_impls.split(",") if x] if accel.kind == "brute" else [""]

    def rj_render(impl, frames, seed, warmup, **kw):
        if impl and impl != getattr(rj_render, "impl", None):
            brute._IMPL = impl
            jax.clear_caches()  # _IMPL is read at trace time: retrace and recompile the frame
            rj_render.impl = impl
        return render(scene, cfg, frames, seed=seed, warmup=warmup, accel=accel, **kw)

    names = {i: f"restirjax vanilla ({accel.kind}{', ' + i if i else ''})" for i in impls}
    for i in impls:
        r = rj_render(i, 1, 0, a.warmup)  # compile + warm-up
        lines.append(f"{names[i]}: first frame (compile) {r.compile_s:.2f} s")
        print(lines[-1], flush=True)
    mi1, mib = "Mitsuba (1 spp/pass)", f"Mitsuba ({a.mi_spp} spp/pass)"
    hdr = ["round", "renderer", "ms per 1 spp", "M samples/s", "× Mitsuba 1 spp/pass (same round)",
           f"× Mitsuba {a.mi_spp} spp/pass (same round)"]
    lines += ["", "| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    print("\n".join(lines[-3:]), flush=True)
    ms = {}  # renderer -> per-round ms per spp
    if worker is not None and a.mi_spp:
        worker.render_ms(2, a.mi_spp)  # its warm-up (another kernel)

    def row(k, name, v, m1, mb):
        ratio = lambda m: f"{m / v:.3f}" if np.isfinite(m) else "—"  # noqa: E731
        lines.append(f"| {k} | {name} | {v:.2f} | {n_px / v / 1e3:.3f} | {ratio(m1)} | {ratio(mb)} |")
        print(lines[-1], flush=True)

    for k in range(a.rounds):
        cur = {}
        if worker is not None:
            cur[mi1] = float(np.median(worker.render_ms(a.frames)))
            if a.mi_spp:
                cur[mib] = float(np.median(worker.render_ms(max(2, a.frames // a.mi_spp), a.mi_spp))) / a.mi_spp
        for i in impls:
            cur[names[i]] = rj_render(i, a.frames, 1 + k, 1).ms_per_frame
        for name, v in cur.items():
            ms.setdefault(name, []).append(v)
            row(k + 1, name, v, cur.get(mi1, float("nan")), cur.get(mib, float("nan")))
    med = {name: float(np.median(v)) for name, v in ms.items()}
    for name, v in med.items():
        row("median", name, v, med.get(mi1, float("nan")), med.get(mib, float("nan")))
    if len(impls) > 1:
        lines.append("")
        lines.append(f"restirjax {impls[-1]} vs {impls[0]}: {med[names[impls[0]]] / med[names[impls[-1]]]:.2f}x")
        print(lines[-1], flush=True)
    if worker is not None and a.check_spp:
        rimg = rj_render(impls[-1], a.check_spp, 99, 0, timing=False).image
        lines += ["", f"mean image ({a.check_spp} spp) restirjax {np.round(rimg.reshape(-1, 3).mean(0), 4).tolist()}, "
                      f"Mitsuba {np.round(worker.mean(a.check_spp), 4).tolist()}"]
        print(lines[-1], flush=True)
    if worker is not None:
        worker.close()
    shutil.rmtree(tmp, ignore_errors=True)
    if a.out:
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
