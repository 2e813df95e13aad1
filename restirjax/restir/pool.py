"""Cell pools: per-cell slots of reservoirs written by the main pass and read by later pixels.

``restir_2d`` addresses the pool by screen tile (RTXDI's exact data structure: a pixel reservoir plus
a screen-space tile pool).  A cell owns ``slots_per_cell`` slots; each holds a finalized reservoir
``(light, uv, W, M)`` in the (light, uv) measure plus its writer's surface (position, normal, material,
view direction), so a reader can re-evaluate everything that depends on a vertex at its own vertex
(the notebook's reader-eval convention) and weight the writer's domain in the MIS.

Fill (the notebook's ``cellPoolInsert``): the pixels whose N x N Bayer index equals the subframe
(``frame mod N^2``) write their fresh K-RIS winner into slot ``(subframe * writers + rank) mod S`` of
their cell, so a subframe never writes one slot twice (deterministic, race-free) and N^2 subframes
cycle through the pool.  Slot choice never depends on the sample's value (no selection bias).

Read: ``k_pool`` uniformly chosen slots are resampled into the pixel reservoir with the reader's
target, MIS-normalised like RTXDI's Basic mode against the writers' surfaces.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .. import rng
from . import hashgrid
from . import reservoir as rs
from .bridge import Surface, empty_surface, evaluate
from .reuse import dynamic_scan
from ..types import pytree_dataclass


@pytree_dataclass
class Pool:
    res: rs.Reservoir  # (C * S,) slot reservoirs (finalized; light -1 = empty)
    surf: Surface  # (C * S,) the writers' surfaces
    pdf_w: jax.Array  # (C * S,) the writer's solid-angle pdf of its sample (conv_b_writer_pdf only)
    born: jax.Array  # (C * S,) int32: the frame that wrote the slot (-1: never written; pt.pool_max_age reads it)


READ_CONVENTIONS = ("reader_eval", "conv_b_writer_pdf", "conv_a")


def empty_pool(n_cells: int, slots: int) -> Pool:
    n = n_cells * slots
    return Pool(res=rs.empty(n), surf=empty_surface(n), pdf_w=jnp.zeros((n,), jnp.float32),
                born=jnp.full((n,), -1, jnp.int32))


def bayer_matrix(n: int):
    """The n x n Bayer ordered-dither matrix (n a power of two), values 0 .. n^2 - 1."""
    m = jnp.zeros((1, 1), jnp.int32)
    while m.shape[0] < n:
        m = jnp.block([[4 * m, 4 * m + 2], [4 * m + 3, 4 * m + 1]])
    return m


def screen_cells(width: int, height: int, tile: int):
    """Cell id (screen tile) and rank of every pixel among its tile's writers of one Bayer phase."""
    idx = jnp.arange(width * height, dtype=jnp.int32)
    px, py = idx % width, idx // width
    tiles_x = -(-width // tile)
    cell = (py // tile) * tiles_x + px // tile
    return cell, tiles_x * (-(-height // tile))


def bayer_writers(width: int, height: int, n: int, frame):
    """(W * H,) bool: the pixels whose ``bayer_matrix(n)`` entry is this frame's phase (``frame mod n^2``)."""
    idx = jnp.arange(width * height, dtype=jnp.int32)
    sub = (frame % (n * n)).astype(jnp.int32)
    return bayer_matrix(n)[(idx // width) % n, (idx % width) % n] == sub


def hashed_slot(lane, frame, slots: int, salt=0):
    """A world-space writer's slot in its cell: hash(lane, frame, salt) mod ``slots`` (value-independent;
    ``salt``: a second insert of the same lane, or the path vertex of a secondary writer)."""
    h = hashgrid._mix(lane.astype(jnp.uint32) * jnp.uint32(2654435761) ^ jnp.asarray(frame, jnp.uint32)
                      ^ (jnp.asarray(salt, jnp.uint32) * jnp.uint32(0x9E3779B9)))
    return (h % jnp.uint32(slots)).astype(jnp.int32)


def claim_slots(keys, cell, check, want, lane, frame, slots: int, n_slots: int, salt=0):
    """World-space writers ``want`` claim empty buckets (``hashgrid.claim``) and get one hashed slot each of the
    cell they own (``unique_slots``: one writer per slot, the largest ``lane`` id: the pixel index, so the choice
    never depends on lane order).  Returns (keys, destination slots, collisions: writers
    whose bucket another cell owns)."""
    keys = hashgrid.claim(keys, cell, check, want)
    owned = keys[cell] == check
    dst = unique_slots(n_slots, cell * slots + hashed_slot(lane, frame, slots, salt), want & owned, lane)
    return keys, dst, jnp.sum(want & ~owned).astype(jnp.int32)


class Addressing(NamedTuple):
    """How a world-space pool's cells are keyed and filled beyond restir_3d's single level: ``key_normal`` (static:
    the normal octant joins the key, ``hashgrid.normal_tag``), ``write_levels`` (traced: pyramid writes at that
    many coarser levels, ``insert_coarser``) within the static ``max_write_levels``.  pt sets them
    (``pt.key_normal``, ``pt.write_levels``); ``PLAIN`` is restir_3d's own."""

    key_normal: bool = False
    write_levels: Any = 0
    max_write_levels: int = 0

    def tag(self, n):
        """The key tag of surfaces with normals ``n`` (None: untagged)."""
        return hashgrid.normal_tag(n) if self.key_normal else None


PLAIN = Addressing()
LEVEL_SALT = 1 << 8  # hashed_slot salt step of a pyramid write (above the path-vertex salts j <= 65)


def insert_coarser(scene, P: Pool, keys, x, level, tag, want, lane, frame, slots: int, r: rs.Reservoir, s: Surface,
                   pdf_w, n_levels, max_levels: int, salt=0):
    """Pyramid writes (pathtracing.md §2, multilevel fill): the writers ``want`` (their cell at ``level``, point
    ``x``, key ``tag``) also insert ``r`` into their cells at level + 1 ... level + ``n_levels`` (traced, at most
    the static ``max_levels``; never past the grid's last level), claiming buckets as at their own level
    (``claim_slots``, slot salt ``salt + LEVEL_SALT i``).  Each level runs under ``lax.cond`` (skipped where no
    writer goes that high).  Cell choice never depends on a sample's value, so this cannot bias a read.
    Returns (pool, keys, collisions)."""
    base = hashgrid.base_size(scene)
    n_tot = P.res.light.shape[0]
    coll = jnp.int32(0)
    for i in range(1, max_levels + 1):
        w = want & (i <= n_levels) & (level + i < hashgrid.N_LEVELS)

        def write(P, keys, w=w, i=i):
            cell, check, _ = hashgrid.lookup(keys, x, level + i, base, tag)
            keys, dst, c = claim_slots(keys, cell, check, w, lane, frame, slots, n_tot, salt + LEVEL_SALT * i)
            return insert_at(P, dst, r, s, pdf_w, frame), keys, c

        P, keys, c = jax.lax.cond(jnp.any(w), write, lambda P, keys: (P, keys, jnp.int32(0)), P, keys)
        coll = coll + c
    return P, keys, coll


def writer_pdf(scene, s: Surface, r: rs.Reservoir, convention: str):
    """The writer's own solid-angle pdf of its sample, stored with the slot for ``conv_b_writer_pdf`` (else None)."""
    return evaluate(scene, s, r.light, r.uv)[2].pdf if convention == "conv_b_writer_pdf" else None


def writer_lanes(width: int, height: int, n: int, phase):
    """Pixel indices of the Bayer phase's writers (static count ceil(W/n) * ceil(H/n)) and validity.

    The writers of phase ``phase`` are the pixels whose ``bayer_matrix(n)`` entry equals it: one per
    n x n block, at the same offset in every block.  Gathering them lets a pass that only writers run
    (the pre-pass) cost 1/n^2 of a full-screen pass.
    """
    b = bayer_matrix(n).reshape(-1)
    pos = jnp.argmax(b == phase).astype(jnp.int32)
    oy, ox = pos // n, pos % n
    wx, wy = -(-width // n), -(-height // n)
    j = jnp.arange(wx * wy, dtype=jnp.int32)
    px, py = ox + n * (j % wx), oy + n * (j // wx)
    valid = (px < width) & (py < height)
    return jnp.where(valid, py * width + px, 0), valid


def insert_ris(scene, pool: Pool, dst, r: rs.Reservoir, s: Surface, m_cap, key, frame) -> Pool:
    """Bitterli RIS at insert (a failed approach kept as a switch): the slot's old reservoir and the
    writer's winner are resampled with the *writer's* target, 1/M normalised, M capped at ``m_cap``;
    the slot then claims the writer's surface.  Biases the pool toward the writer's shading point."""
    n_tot = pool.res.light.shape[0]
    d = jnp.clip(dst, 0, n_tot - 1)
    old = rs.sanitize(jax.tree.map(lambda a: a[d], pool.res))
    old = old.replace(light=jnp.where(dst < n_tot, old.light, -1), M=jnp.minimum(old.M, m_cap))
    u = jax.random.uniform(key, (2, dst.shape[0]))
    ph_old = evaluate(scene, s, old.light, old.uv)[1]
    m = rs.combine(rs.empty(dst.shape[0]), old, ph_old, u[0])
    m = rs.combine(m, r, r.p_hat, u[1])
    m = rs.finalize(m, 1.0, m.M)
    return insert_at(pool, dst, m, s, frame=frame)


def insert_at(pool: Pool, dst, r: rs.Reservoir, s: Surface, pdf_w=None, frame=0) -> Pool:
    """Scatter lanes into slots ``dst`` (out of range: dropped), stamped with the writing ``frame``.  Callers make
    ``dst`` collision-free."""
    put = lambda a, b: a.at[dst].set(b, mode="drop")  # noqa: E731
    pw = pool.pdf_w if pdf_w is None else put(pool.pdf_w, pdf_w)
    born = put(pool.born, jnp.broadcast_to(jnp.asarray(frame, jnp.int32), dst.shape))
    return Pool(res=jax.tree.map(put, pool.res, r), surf=jax.tree.map(put, pool.surf, s), pdf_w=pw, born=born)


def unique_slots(n_slots_total: int, dst, want, ids=None):
    """Keep one writer per destination slot (the largest id: deterministic; ``ids`` (N,) distinct non-negative
    int32, default the lane index); others dropped."""
    lane = jnp.arange(dst.shape[0], dtype=jnp.int32) if ids is None else ids
    d = jnp.where(want, dst, n_slots_total)
    winner = jnp.full((n_slots_total,), -1, jnp.int32).at[d].max(lane, mode="drop")
    ok = want & (winner[jnp.clip(d, 0, n_slots_total - 1)] == lane)
    return jnp.where(ok, dst, n_slots_total)


def read(scene, pool: Pool, slots: int, cell, k_max: int, k, state: rs.Reservoir, s: Surface, key, can_read=None,
         convention: str = "reader_eval", max_age=None, frame=None):
    """Resample ``k`` (<= k_max) uniformly drawn slots of each lane's cell into ``state``.

    ``convention`` (how a reader weights a slot, selectable to reproduce the notebook's diagnoses):
    ``reader_eval`` (canonical) — the target and its solid-angle pdf are evaluated at the reader;
    ``conv_b_writer_pdf`` — the writer's solid-angle pdf is used in place of the reader's (the
    notebook's failure: the weight is off by pdf_reader / pdf_writer = (r_r^2 cos_w) / (r_w^2 cos_r),
    bright where readers are farther from the light than writers); ``conv_a`` — reader-evaluated
    targets but the merge is normalised by 1/M (no MIS against the writers' domains).
    ``max_age`` (traced; None or 0: never): a slot written more than ``max_age`` frames before ``frame`` counts as
    empty (pt.pool_max_age: a drawn slot is dropped from the merge and from the MIS alike, whatever it holds).
    Returns (state, lists for normalisation): slot indices (k_max, N) and their validity.
    """
    n = s.hit.shape[0]
    u = rng.uniform_key(key, (2, k_max, n), lane_axis=2)
    slot = jnp.minimum((u[0] * slots).astype(jnp.int32), slots - 1)
    q = cell[None] * slots + slot
    ok = (jnp.arange(k_max)[:, None] < k) & s.hit[None]
    if can_read is not None:
        ok = ok & can_read[None]
    if max_age is not None:
        age = jnp.asarray(frame, jnp.int32) - pool.born[q]
        ok = ok & ((max_age <= 0) | (age <= max_age))

    def step(carry, xs):
        st, src = carry
        qq, okk, uu, i = xs
        pr = rs.sanitize(jax.tree.map(lambda a: a[qq], pool.res))
        pr = pr.replace(light=jnp.where(okk, pr.light, -1), M=jnp.where(okk, pr.M, 0.0))
        _, ph, ls, _ = evaluate(scene, s, pr.light, pr.uv)
        if convention == "conv_b_writer_pdf":
            pw = pool.pdf_w[qq]
            ph = jnp.where(pw > 0, ph * ls.pdf / jnp.where(pw > 0, pw, 1.0), 0.0)
        st, took = rs.combine(st, pr, ph, uu, return_take=True)
        return (st, jnp.where(took, i, src)), None

    (state, src), _ = dynamic_scan(step, (state, jnp.full((n,), -1, jnp.int32)),
                                   (q, ok, u[1], jnp.arange(k_max, dtype=jnp.int32)), jnp.clip(k, 0, k_max))
    return state, q, ok, src


def finalize_read(scene, pool: Pool, merged: rs.Reservoir, q, ok, src, k, own, convention: str) -> rs.Reservoir:
    """W of a ``read`` result: 1/M (``conv_a``) or Basic MIS over the reader's own domain (``own`` = its target x
    M, 0 for pool-only) and the read slots' writers (``mis_terms``)."""
    if convention == "conv_a":
        return rs.finalize(merged, 1.0, merged.M)
    pi_w, pi_sum_w = mis_terms(scene, pool, q, ok, src, merged, k)
    pi = jnp.where(src >= 0, pi_w, merged.p_hat)
    return rs.finalize(merged, pi, own + pi_sum_w)


def mis_terms(scene, pool: Pool, q, ok, src, state: rs.Reservoir, k=None):
    """Basic-mode MIS sums over the pool inputs: (pi of the selected sample, sum_j M_j p_hat_j(y))."""
    def step(carry, xs):
        pi, pi_sum = carry
        qq, okk, i = xs
        ws = jax.tree.map(lambda a: a[qq], pool.surf)
        ph = evaluate(scene, ws, jnp.where(okk, state.light, -1), state.uv)[1]
        m = jnp.where(okk, pool.res.M[qq], 0.0)
        return (jnp.where(src == i, ph, pi), pi_sum + ph * m), None

    n = state.light.shape[0]
    n_rows = q.shape[0] if k is None else jnp.clip(k, 0, q.shape[0])
    (pi, pi_sum), _ = dynamic_scan(step, (jnp.zeros((n,)), jnp.zeros((n,))),
                                   (q, ok, jnp.arange(q.shape[0], dtype=jnp.int32)), n_rows)
    return pi, pi_sum
