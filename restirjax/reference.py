"""Cached reference images: converged ``vanilla`` renders of the same direct-illumination quantity, or
(``integrator="pt"``, ``bounces=b``) converged ``pt`` renders of the b-bounce quantity (vanilla DI at every
vertex, the same sampler, Russian roulette off; pathtracing.md §1.5).  DI references keep their keys; a
``pt`` key adds the integrator and b.

A reference is stored as ``results/references/<scene>/<key>.exr`` (the mean) with ``<key>.var.exr``
(per-pixel variance of one frame, for Z-tests) and ``<key>.json`` (its settings).  The key hashes the
scene content, the resolution, the settings and the code of every package module the reference path
can run (``code_files()``: all of ``restirjax`` but the ReSTIR-only, metrics and CLI modules in
``REFERENCE_EXCLUDE``, so a new module is covered by default), so a change to any of them renders a
fresh reference instead of reusing a stale one.  Code is hashed as its abstract syntax tree with
docstrings removed: comments, docstrings and formatting do not change a key, code does.

A rendered reference with NaN/Inf values (in the mean or dropped from its frames) or one that is
entirely black or constant (a broken scene would otherwise score as perfect against it) raises
:class:`InvalidReference`; such a render is never written to the cache.  A cached file that is
unreadable or fails the same checks is moved aside (``<name>.corrupt-<timestamp>``) and rendered afresh.

Several jobs (on several hosts) may share one references folder.  Every file is written atomically under
a unique temporary name, the variance and settings first and the mean last: the mean's presence is what
makes a reference cached, so a reader never uses a half-written one.  A variance or settings file
without its mean is a build in progress (or one that was killed): it is left alone and overwritten.  Two
jobs that build the same reference at once (the ladder serialises them with a lock, other callers may
not) render it identically (fixed seed, same code) and the last writer's files win whole.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Iterable

import jax.numpy as jnp
import numpy as np

from .accel import build_accel
from .io import move_aside, read_exr, write_exr
from .io.exr import atomic_write
from .lights.samplers import prepare_scene
from .render import RenderConfig, accumulate, init_state, make_params

# Reference seeds are disjoint from the small seeds that experiment runs use.
REFERENCE_SEED = 0x5EED0000
DEFAULT_SPP = 4096
PACKAGE_ROOT = Path(__file__).resolve().parent
# Modules (paths relative to the package; a trailing "/" names a folder) that a reference render never
# runs: the ReSTIR integrators and their building blocks, image metrics and the command line.  Every
# other module, including ones added later, is part of the reference key; tests/test_reference.py
# traces a fresh reference render and checks that it runs no module outside ``code_files()``.
REFERENCE_EXCLUDE = ("restir/", "integrators/rtxdi.py", "metrics/", "__main__.py")


log = logging.getLogger("restirjax.reference")


class InvalidReference(ValueError):
    """A reference image that must not be used or cached: NaN/Inf pixels, or all black / constant."""


# ---------------------------------------------------------------------------------------------------
# Code version


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    """Drop every statement that is a bare string constant: docstrings (module, class, function) and
    string "comments" between statements.  Such a statement does nothing but set a ``__doc__``."""
    for node in ast.walk(tree):
        for field in ("body", "orelse", "finalbody"):
            body = getattr(node, field, None)
            if isinstance(body, list):
                setattr(node, field, [s for s in body if not (isinstance(s, ast.Expr) and isinstance(
                    s.value, ast.Constant) and isinstance(s.value.value, str))])
    return tree


def _canon(node) -> str:
    """``ast.dump`` without positions, written out here so that it does not depend on the Python
    version's ``dump`` defaults: empty and absent fields are left out (3.13's ``show_empty=False``)."""
    if isinstance(node, ast.AST):
        fields = ((f, getattr(node, f, None)) for f in node._fields)
        return f"{type(node).__name__}({','.join(f'{f}={_canon(v)}' for f, v in fields if v is not None and v != [])})"
    if isinstance(node, list):
        return f"[{','.join(_canon(x) for x in node)}]"
    return repr(node)


@functools.lru_cache(maxsize=256)
def normalized_source(src: str | bytes) -> str:
    """What the code version hashes of one module: its AST without docstrings or positions (comments
    and formatting are not in it).  Source that does not parse is used as it is."""
    try:
        return _canon(_strip_docstrings(ast.parse(src)))
    except (SyntaxError, ValueError):
        return "unparsed:" + (src.decode("utf-8", "replace") if isinstance(src, bytes) else src)


def hash_sources(root: str | os.PathLike, files: Iterable[str]) -> str:
    """Hash of the named modules (paths relative to ``root``): each file's path and normalized source."""
    h = hashlib.sha256()
    root = Path(root)
    for f in sorted(files):
        h.update(f.encode() + b"\0")
        h.update(normalized_source((root / f).read_bytes()).encode() + b"\0")
    return h.hexdigest()[:12]


def _excluded(rel: str) -> bool:
    return any(rel.startswith(e) if e.endswith("/") else rel == e for e in REFERENCE_EXCLUDE)


def code_files(everything: bool = False, root: str | os.PathLike | None = None) -> tuple[str, ...]:
    """Package modules (relative paths) in the code version: every ``.py`` file of the package, less
    ``REFERENCE_EXCLUDE`` unless ``everything``."""
    root = Path(root) if root is not None else PACKAGE_ROOT
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*.py"))
    return tuple(f for f in files if everything or not _excluded(f))


@functools.lru_cache(maxsize=2)
def code_version(everything: bool = False) -> str:
    """Hash of the estimator's code: the modules a reference render can run, or (``everything``) every
    module of the package (the ladder keys its runs on this, so a changed estimator never reuses old
    runs).  Docstring, comment and formatting edits keep it.  Read once per process."""
    return hash_sources(PACKAGE_ROOT, code_files(everything))


REFERENCE_INTEGRATORS = ("vanilla", "pt")


def reference_key(scene, width: int, height: int, spp: int, sampler: str = "power", integrator: str = "vanilla",
                  bounces: int = 0, only_bounce: int = -1) -> str:
    """The cache key of a reference; ``integrator="vanilla"`` (DI) keys have no integrator or b field, and a full
    pt image (``only_bounce`` -1) none for the bounce."""
    d = {"scene": scene.content_hash, "w": width, "h": height, "spp": spp, "sampler": sampler,
         "seed": REFERENCE_SEED, "code": code_version()}
    if integrator != "vanilla":
        d.update(integrator=integrator, b=int(bounces))
        if only_bounce >= 0:
            d.update(only=int(only_bounce))
    blob = json.dumps(d, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def reference_dir(results_dir: str | os.PathLike | None = None) -> Path:
    base = Path(results_dir) if results_dir is not None else Path(os.environ.get("RESTIRJAX_RESULTS", "results"))
    return base / "references"


# ---------------------------------------------------------------------------------------------------
# Validation


def check_reference(mean, var, what: str, *, dropped: int = 0, cached: bool = False) -> None:
    """Raise :class:`InvalidReference` unless ``mean`` / ``var`` (H, W, 3) make a usable reference:
    every value finite, ``dropped`` (non-finite pixel samples left out of the frames) zero, and the
    mean neither all zeros nor (over more than one pixel) constant.  ``what`` names the reference."""
    mean, var = np.asarray(mean), np.asarray(var)
    tail = ("it is moved aside and rendered afresh" if cached else "nothing was cached")
    bad = int(np.count_nonzero(~np.all(np.isfinite(mean), axis=-1) | ~np.all(np.isfinite(var), axis=-1)))
    if bad or dropped:
        parts = [f"{bad} non-finite (NaN/Inf) pixel(s) of {mean.shape[0] * mean.shape[1]}"]
        if dropped:
            parts.append(f"{dropped} non-finite pixel sample(s) dropped from its frames")
        raise InvalidReference(f"{what} has {' and '.join(parts)}; {tail}")
    if not np.any(mean):
        raise InvalidReference(f"{what} is entirely black (all zeros): a broken scene would score as "
                               f"perfect against it; {tail}")
    flat = mean.reshape(-1, mean.shape[-1])
    if len(flat) > 1 and np.all(flat == flat[0]):
        raise InvalidReference(f"{what} is constant (every pixel {tuple(float(c) for c in flat[0])}): a broken "
                               f"scene would score as perfect against it; {tail}")


def _read_cached(scene, width, height, path, vpath, meta):
    mean, var = read_exr(path), read_exr(vpath)
    if mean.shape != (height, width, 3) or var.shape != (height, width, 3):
        raise InvalidReference(f"cached reference {path} for scene {scene.name!r} is {mean.shape[1]}x{mean.shape[0]} "
                               f"(variance {var.shape[1]}x{var.shape[0]}), not {width}x{height}")
    dropped = 0
    try:
        dropped = int(json.loads(meta.read_text()).get("nonfinite", 0))
    except (OSError, ValueError, TypeError, AttributeError):
        pass  # settings file missing or unreadable: it is informational only
    check_reference(mean, var, f"cached reference {path} (scene {scene.name!r}, {width}x{height})",
                    dropped=dropped, cached=True)
    return mean, var, path


def ensure_reference(scene, width: int, height: int, *, spp: int = DEFAULT_SPP, sampler: str = "power",
                     results_dir=None, chunk: int = 64, progress=None, accel=None, integrator: str = "vanilla",
                     bounces: int = 0, only_bounce: int = -1):
    """Return ``(mean (H,W,3), var (H,W,3), path)``, rendering and caching the reference if missing.

    ``integrator``: ``vanilla`` (direct illumination; ``bounces`` ignored) or ``pt`` at ``bounces`` = b
    (RR off); every error against a pt run must use the reference of its b.  ``only_bounce`` = k >= 0: the pt
    image of bounce k alone (``pt.only_bounce``; its expectation is the same at every b >= k, so the ladder keys
    it at b = k).

    Raises :class:`InvalidReference` (and caches nothing) when the rendered reference has NaN/Inf
    pixels, dropped non-finite samples, or is all black or constant.  A cached reference that cannot
    be used (unreadable: truncated, garbage or empty EXR; its variance or mean file missing; wrong size;
    or one that reads but fails the same checks) is logged as a warning naming the file and why, moved
    aside (``<name>.corrupt-<timestamp>``, with its ``.var.exr`` / ``.json``) and rendered afresh; a
    fresh render that is still invalid raises :class:`InvalidReference`.
    """
    if spp <= 0:
        raise ValueError(f"reference spp={spp} must be > 0")
    if integrator not in REFERENCE_INTEGRATORS:
        raise ValueError(f"reference integrator={integrator!r} is not one of {list(REFERENCE_INTEGRATORS)}")
    bounces = int(bounces) if integrator == "pt" else 0
    only_bounce = int(only_bounce) if integrator == "pt" else -1
    if only_bounce > bounces:
        raise ValueError(f"reference only_bounce={only_bounce} > bounces={bounces}: that bounce is not rendered")
    key = reference_key(scene, width, height, spp, sampler, integrator, bounces, only_bounce)
    d = reference_dir(results_dir) / scene.name
    path, vpath, meta = d / f"{key}.exr", d / f"{key}.var.exr", d / f"{key}.json"
    if path.exists():  # the mean is written last: without it there is no cached reference (yet)
        why = None
        if not vpath.exists():
            why = f"incomplete cached reference ({vpath.name} is missing)"
        else:
            try:
                return _read_cached(scene, width, height, path, vpath, meta)
            except Exception as e:  # unreadable (truncated, garbage, empty) or invalid: heal, never crash
                why = f"unusable cached reference ({type(e).__name__}: {e})"
        for p in (path, vpath, meta):
            if p.exists():
                move_aside(p, why, logger=log)
    if integrator == "pt":
        from .integrators.pt import PTStatic

        # one compiled frame for every b up to the default capacity (b's image does not depend on it)
        cfg = RenderConfig(variant="pt", sampler=sampler, width=width, height=height,
                           pt=PTStatic(max_bounces=max(bounces, PTStatic().max_bounces)))
        pt_knobs = {"bounces": bounces, "rr": False, "only_bounce": only_bounce}
    else:
        cfg = RenderConfig(variant="vanilla", sampler=sampler, width=width, height=height)
        pt_knobs = None
    t0 = time.perf_counter()
    scene = prepare_scene(scene, sampler)
    accel = accel if accel is not None else build_accel(scene)
    params = make_params(REFERENCE_SEED, cfg, pt=pt_knobs)
    state = init_state(cfg, scene)
    s1 = np.zeros((height, width, 3), np.float64)
    s2 = np.zeros_like(s1)
    nonfinite = 0
    done = 0
    # ``accumulate``'s counters are int32 per call (one frame's count <= the pixel count): keep a chunk's
    # sum below 2**31 and sum the chunks here in Python ints.
    chunk = max(1, min(int(chunk), (2**31 - 1) // max(width * height, 1)))
    while done < spp:
        n = min(chunk, spp - done)
        state, a, a2, tot = accumulate(cfg, scene, accel, state, params, jnp.uint32(done), jnp.int32(n))
        s1 += np.asarray(a, np.float64)
        s2 += np.asarray(a2, np.float64)
        nonfinite += int(tot.nonfinite)
        done += n
        if progress is not None:
            progress.update(n)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/Inf are counted and rejected just below
        mean = s1 / spp
        var = np.maximum(s2 / spp - mean * mean, 0.0) * spp / max(spp - 1, 1)
    mean32, var32 = mean.astype(np.float32), var.astype(np.float32)
    what = "" if integrator == "vanilla" else f", {integrator} b={bounces}" + (
        f" bounce {only_bounce} only" if only_bounce >= 0 else "")
    check_reference(mean32, var32, f"reference for scene {scene.name!r} at {width}x{height} ({spp} spp, "
                    f"sampler {sampler}{what})", dropped=nonfinite)
    d.mkdir(parents=True, exist_ok=True)
    # variance and settings first, the mean last (its presence commits the reference; module docstring)
    write_exr(vpath, var32)
    _atomic_write_text(meta, json.dumps({"scene": scene.name, "label": scene.label, "content_hash": scene.content_hash,
                                         "width": width, "height": height, "spp": spp, "sampler": sampler,
                                         "seed": REFERENCE_SEED, "code_version": code_version(),
                                         "nonfinite": nonfinite,
                                         **({} if integrator == "vanilla" else {"integrator": integrator,
                                                                                 "b": bounces,
                                                                                 "only_bounce": only_bounce})},
                                         indent=1))
    write_exr(path, mean32)
    log.info("reference %s rendered (%dx%d, %d spp%s) in %.1f s -> %s", scene.name, width, height, spp, what,
             time.perf_counter() - t0, path)
    return mean32, var32, path


def _atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` under a temporary name unique to this host and process, then rename it."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
