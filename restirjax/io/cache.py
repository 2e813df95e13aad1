"""Caches that heal: a cached file that cannot be used is reported and moved aside, never deleted.

``move_aside(path, why)`` logs a warning naming the file and the reason, and renames it to
``<name>.corrupt-<UTC timestamp>`` (``-<n>`` appended when that name is taken) in the same folder, so
the caller can rebuild it under its own name and the bad file stays for inspection.
"""
from __future__ import annotations

import datetime as _dt
import logging
import os
from pathlib import Path

log = logging.getLogger("restirjax.cache")


def move_aside(path, why: str, tag: str = "corrupt", logger: logging.Logger | None = None) -> Path | None:
    """Rename ``path`` to ``<name>.<tag>-<timestamp>[-n]`` beside it and log a warning naming it and
    ``why``.  Returns the new path, or None when ``path`` no longer exists (another process moved it)."""
    path = Path(path)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S")
    dest = path.with_name(f"{path.name}.{tag}-{stamp}")
    n = 1
    while dest.exists():
        dest = path.with_name(f"{path.name}.{tag}-{stamp}-{n}")
        n += 1
    try:
        os.replace(path, dest)
    except FileNotFoundError:
        return None
    (logger or log).warning("%s: %s; moved aside to %s and rebuilding it", path, why, dest.name)
    return dest
