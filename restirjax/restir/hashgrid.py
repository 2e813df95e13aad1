"""Multilevel spatial hash grid over world space (the restir_3d cell pool's addressing).

Entry level from the pixel footprint (Boisse 2021 / Capsaicin's hash-grid cache, restir_reference.md
§4.2): a cell spans ``footprint_px`` pixels at the shading point, ``s = footprint_px * pixel_size(x)``,
quantised to a power of two of the finest size ``base``: ``level = clip(round(log2(s / base)), 0,
levels - 1)`` (monotone in the footprint), cell ``c = floor(x / (base 2^level))``.  The key
(c, level) hashes into a fixed-capacity table (static capacity, a power of two); the bucket stores a
32-bit checksum of the key (0 = empty).  A bucket is claimed by the largest checksum among this
frame's writers that find it empty; a writer or reader whose checksum differs from the bucket's is a
*collision*: counted, its insert dropped, its read a miss — never silently merged with another cell.

An optional per-point ``tag`` (``normal_tag``: the octant of the normal, SHaRC's 3 sign bits, ``pt.key_normal``)
joins the key, so surfaces of opposite orientation in one cube (a thin wall's two sides) own separate cells.
"""
from __future__ import annotations

import jax.numpy as jnp

N_LEVELS = 24


def _mix(h):
    """32-bit integer finaliser (murmur3 fmix32)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def auto_capacity(width: int, height: int, footprint_px: float = 16.0) -> int:
    """Default table size: a power of two >= 2x the screen's cells at ``footprint_px`` (min 1024).

    At 1920x1080 and 16 px: 16384 buckets (x 128 slots: ~170 MB of pool).  The table is static; a
    traced footprint much smaller than 16 px needs an explicit ``hash_capacity``.
    """
    cells = -(-width // int(footprint_px)) * -(-height // int(footprint_px))
    return max(1024, 1 << int(2 * cells - 1).bit_length())


def base_size(scene):
    """The finest cell size of the grid: ``scene.scale * 2^-18``."""
    return scene.scale * 2.0**-18


def pixel_size(cam, depth, height: int):
    """World-space size of one pixel at distance ``depth`` from a pinhole camera."""
    return 2.0 * depth * cam.tan_half_fov / height


def level_of(footprint_world, base):
    """Grid level whose cell size best matches ``footprint_world`` (monotone, clipped)."""
    ratio = jnp.maximum(footprint_world / base, 1e-30)
    return jnp.clip(jnp.round(jnp.log2(ratio)), 0, N_LEVELS - 1).astype(jnp.int32)


def cell_size(level, base):
    """World-space edge of a cell at ``level`` (finest cell ``base``)."""
    return base * jnp.exp2(level.astype(jnp.float32))


def cell_coords(x, level, base):
    size = cell_size(level, base)
    return jnp.floor(x / size[:, None]).astype(jnp.int32)


def normal_tag(n):
    """(N,) uint32 key tag of normals ``n`` (N, 3): 1 + their octant (the sign bits of x, y, z), never 0."""
    bits = (n[:, 0] >= 0).astype(jnp.uint32) | ((n[:, 1] >= 0).astype(jnp.uint32) << 1) | \
        ((n[:, 2] >= 0).astype(jnp.uint32) << 2)
    return bits + jnp.uint32(1)


def hash_key(c, level, tag=None):
    """(bucket hash, checksum != 0) of integer cell coordinates (N, 3) at ``level`` (N,) (and ``tag`` (N,) uint32,
    e.g. ``normal_tag``; None or 0: untagged, the plain key)."""
    u = c.astype(jnp.uint32)
    lv = level.astype(jnp.uint32)
    if tag is not None:
        lv = lv | (jnp.asarray(tag, jnp.uint32) << 5)  # levels < 32 take the low 5 bits
    h1 = _mix(u[:, 0] * jnp.uint32(73856093) ^ _mix(u[:, 1] * jnp.uint32(19349663) ^ _mix(
        u[:, 2] * jnp.uint32(83492791) ^ lv)))
    h2 = _mix(h1 ^ jnp.uint32(0x9E3779B9)) | jnp.uint32(1)
    return h1, h2


def lookup(keys, x, level, base, tag=None):
    """Bucket index and checksum of each point (``tag``: see ``hash_key``); ``hit`` where the bucket holds this key."""
    h1, h2 = hash_key(cell_coords(x, level, base), level, tag)
    cap = keys.shape[0]
    bucket = (h1 & jnp.uint32(cap - 1)).astype(jnp.int32)
    return bucket, h2, keys[bucket] == h2


def claim(keys, bucket, check, want):
    """Claim empty buckets for the writers in ``want``: the largest checksum wins (deterministic)."""
    cap = keys.shape[0]
    empty = keys[bucket] == 0
    dst = jnp.where(want & empty, bucket, cap)
    cand = jnp.zeros((cap,), jnp.uint32).at[dst].max(check, mode="drop")
    return jnp.where(keys == 0, cand, keys)
