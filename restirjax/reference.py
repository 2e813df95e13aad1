"""Cached reference images: converged ``vanilla`` renders of the same direct-illumination quantity.

A reference is stored as ``results/references/<scene>/<key>.exr`` (the mean) with ``<key>.var.exr``
(per-pixel variance of one frame, for Z-tests) and ``<key>.json`` (its settings).  The key hashes the
scene content, the resolution, the settings and the source of every module the estimator runs, so a
change to any of them renders a fresh reference instead of reusing a stale one.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .accel import build_accel
from .io import read_exr, write_exr
from .lights.samplers import prepare_scene
from .render import RenderConfig, accumulate, init_state, make_params

# Reference seeds are disjoint from the small seeds that experiment runs use.
REFERENCE_SEED = 0x5EED0000
DEFAULT_SPP = 4096
_CODE_FILES = ("render.py", "rng.py", "sampling.py", "bsdf.py", "integrators/gbuffer.py",
               "integrators/vanilla.py", "lights/lights.py", "lights/samplers.py", "lights/light_bvh.py",
               "lights/pdf_mipmap.py")


@functools.lru_cache(maxsize=2)
def code_version(everything: bool = False) -> str:
    """Hash of the estimator's source: the reference path's modules, or (``everything``) every module
    of the package (the ladder keys its runs on this, so a changed estimator never reuses old runs).
    Read once per process."""
    h = hashlib.sha256()
    root = Path(__file__).parent
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*.py")) if everything else _CODE_FILES
    for f in files:
        if everything:
            h.update(f.encode())
        h.update((root / f).read_bytes())
    return h.hexdigest()[:12]


def reference_key(scene, width: int, height: int, spp: int, sampler: str = "power") -> str:
    blob = json.dumps({"scene": scene.content_hash, "w": width, "h": height, "spp": spp,
                       "sampler": sampler, "seed": REFERENCE_SEED, "code": code_version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def reference_dir(results_dir: str | os.PathLike | None = None) -> Path:
    base = Path(results_dir) if results_dir is not None else Path(os.environ.get("RESTIRJAX_RESULTS", "results"))
    return base / "references"


def ensure_reference(scene, width: int, height: int, *, spp: int = DEFAULT_SPP, sampler: str = "power",
                     results_dir=None, chunk: int = 64, progress=None, accel=None):
    """Return ``(mean (H,W,3), var (H,W,3), path)``, rendering and caching the reference if missing."""
    if spp <= 0:
        raise ValueError(f"reference spp={spp} must be > 0")
    key = reference_key(scene, width, height, spp, sampler)
    d = reference_dir(results_dir) / scene.name
    path, vpath, meta = d / f"{key}.exr", d / f"{key}.var.exr", d / f"{key}.json"
    if path.exists() and vpath.exists():
        return read_exr(path), read_exr(vpath), path
    cfg = RenderConfig(variant="vanilla", sampler=sampler, width=width, height=height)
    scene = prepare_scene(scene, sampler)
    accel = accel if accel is not None else build_accel(scene)
    params = make_params(REFERENCE_SEED, cfg)
    state = init_state(cfg, scene)
    s1 = np.zeros((height, width, 3), np.float64)
    s2 = np.zeros_like(s1)
    nonfinite = 0
    done = 0
    while done < spp:
        n = min(chunk, spp - done)
        state, a, a2, tot = accumulate(cfg, scene, accel, state, params, jnp.uint32(done), jnp.int32(n))
        s1 += np.asarray(a, np.float64)
        s2 += np.asarray(a2, np.float64)
        nonfinite += int(tot.nonfinite)
        done += n
        if progress is not None:
            progress.update(n)
    mean = s1 / spp
    var = np.maximum(s2 / spp - mean * mean, 0.0) * spp / max(spp - 1, 1)
    write_exr(vpath, var.astype(np.float32))
    write_exr(path, mean.astype(np.float32))
    d.mkdir(parents=True, exist_ok=True)
    tmp = meta.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"scene": scene.name, "label": scene.label, "content_hash": scene.content_hash,
                               "width": width, "height": height, "spp": spp, "sampler": sampler,
                               "seed": REFERENCE_SEED, "code_version": code_version(),
                               "nonfinite": nonfinite}, indent=1))
    os.replace(tmp, meta)
    return mean.astype(np.float32), var.astype(np.float32), path
