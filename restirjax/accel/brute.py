"""Brute-force ray queries: every ray against every triangle (tiny scenes).

Two lowerings of the same tests (``tri.intersect``) and the same answers (closest hit: the smallest t,
the lowest triangle id among equal t; occluded: any hit):

- ``chunked`` (GPUs; the one of the GPU timings in ``bench/RESULTS.md``): ``lax.map`` over chunks of
  rays, each chunk an (rays, triangles) array, ``argmin`` and ``take_along_axis``.
- ``fused`` (CPUs, issue 13): no (rays, triangles) array.  Triangles go in blocks of ``_BLOCK`` (a
  ``fori_loop`` over blocks; small blocks compiled faster and ran as fast as 32 unrolled triangles); within
  a block the triangles are unrolled, each one's t (inf where missed) is one (rays,) array, and the block's
  minimum t and then its lowest triangle id with that t are two element-wise chains (``minimum`` over the
  block's arrays).  Each t is materialised once (``optimization_barrier``), so the id pass compares the
  very bits the minimum was taken over (XLA contracts a*b + c into FMAs per fusion: recomputing t in
  another fusion could change its last bits).  Blocks are merged in order with a strict ``<``, so ties
  keep the lowest id.  Occluded is one element-wise OR chain per block.  The barycentrics are recomputed
  for the winning triangle only.  The ray-space fields are materialised once (a barrier).  Rays go
  through ``lax.map`` in steps of ``_RAYS_MAX``: a real loop's inputs are materialised, which keeps XLA
  from fusing the caller's producers of o and d (the light / BSDF sampling) into each ray-space field
  (ten copies of that work).  A barrier on the raw inputs was faster still (vanilla Cornell 256²: ~35 vs
  ~53 ms) but it, like a barrier on the answers, changed how XLA fuses the *caller's* code: pt at b = 0
  then no longer equalled vanilla bit for bit (tests/test_pt_viscache.py).
  Measured on the 2-core CPU box: ``bench/RESULTS.md`` ("CPU: restirjax vs Mitsuba 3").

``_IMPL`` picks one: ``"auto"`` (fused on the CPU, chunked elsewhere), ``"fused"`` or ``"chunked"``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from .base import Accel, AccelBackend, AccelOptions, Hit, register_backend
from .tri import _edge, _transform, intersect, ray_space

_ELEMS_PER_CHUNK = 1 << 18  # rays x triangles per chunk (chunked)
_BLOCK = 4  # fused: triangles per unrolled block (a fori_loop over blocks; 4 measured best, see RESULTS)
_RAYS_MAX = 1 << 15  # fused: rays per lax.map step (2**13: 66 ms, 2**15: 53 ms, one step: 112 ms a frame)
_IMPL = "auto"


def build(tri_verts, options: AccelOptions | None = None) -> Accel:
    tv = jnp.asarray(tri_verts, dtype=jnp.float32).reshape(-1, 9)
    opts = (options or AccelOptions()).resolved("brute")
    return Accel(tris=tv, kind="brute", n_tris=int(tv.shape[0]), options=opts)


def _chunked(fn, n_tris, o, d, t_min, t_max):
    n = o.shape[0]
    c = max(1, min(n, _ELEMS_PER_CHUNK // max(n_tris, 1), 8192))
    n_pad = -(-n // c) * c
    pad = n_pad - n

    def p(a, fill):
        if pad == 0:
            return a
        return jnp.concatenate([a, jnp.full((pad,) + a.shape[1:], fill, a.dtype)])

    xs = (p(o, 0.0).reshape(-1, c, 3), p(d, 0.0).reshape(-1, c, 3),
          p(t_min, 0.0).reshape(-1, c), p(t_max, 0.0).reshape(-1, c))
    out = lax.map(lambda x: fn(*x), xs)
    return jax.tree.map(lambda a: a.reshape((n_pad,) + a.shape[2:])[:n], out)


def _all_hits(accel, o, d, t_min, t_max):
    tv = accel.tris
    rs = ray_space(o[:, None, :], d[:, None, :])
    v = [tuple(tv[None, :, 3 * k + j] for j in range(3)) for k in range(3)]
    return intersect(rs, *v, t_min[:, None], t_max[:, None])


def _fused_enabled() -> bool:
    if _IMPL not in ("auto", "fused", "chunked"):
        raise ValueError(f"brute._IMPL={_IMPL!r}: expected 'auto', 'fused' or 'chunked'")
    return _IMPL == "fused" or (_IMPL == "auto" and jax.default_backend() == "cpu")


def _blocks(tv):
    """``(n_blocks, block, tris (n_blocks, block, 9))``: one block of all triangles when there are at most
    ``_BLOCK``, else blocks of ``_BLOCK``, the last padded with NaN triangles (t is NaN: never a hit,
    whatever FMA contraction does to a degenerate triangle's edge functions)."""
    n = tv.shape[0]
    if n <= _BLOCK:
        return 1, n, tv[None]
    nb = -(-n // _BLOCK)
    tv = jnp.concatenate([tv, jnp.full((nb * _BLOCK - n, 9), jnp.nan, tv.dtype)])
    return nb, _BLOCK, tv.reshape(nb, _BLOCK, 9)


def _tri_t(rs, row, t0, t1):
    """t of one triangle (9 scalars) for every ray, inf where it is missed."""
    hit, t, _, _ = intersect(rs, *[tuple(row[3 * k + j] for j in range(3)) for k in range(3)], t0, t1)
    return jnp.where(hit, t, jnp.inf)


def _barycentrics(rs, row):
    """``tri.intersect``'s (b1, b2) of one triangle per ray (``row`` (N, 9)), without its hit test: the
    triangle is already known to be hit, and a recomputed edge function that rounded differently at an
    edge must not turn the weights into unnormalised ones."""
    ax, ay, _ = _transform(rs, *(row[:, j] for j in range(3)))
    bx, by, _ = _transform(rs, *(row[:, 3 + j] for j in range(3)))
    cx, cy, _ = _transform(rs, *(row[:, 6 + j] for j in range(3)))
    u, v, w = _edge(cx, cy, bx, by), _edge(ax, ay, cx, cy), _edge(bx, by, ax, ay)
    det = u + v + w
    inv = 1.0 / jnp.where(det != 0, det, 1.0)
    return v * inv, w * inv


def _fused_closest(tv, o, d, t0, t1) -> Hit:
    n = o.shape[0]
    nb, blk, tb = _blocks(tv)
    rs = lax.optimization_barrier(ray_space(o, d))

    def block(b, blk_tris):
        tts = lax.optimization_barrier([_tri_t(rs, blk_tris[j], t0, t1) for j in range(blk)])
        bt = tts[0]
        for x in tts[1:]:
            bt = jnp.minimum(bt, x)
        bt = lax.optimization_barrier(bt)
        bi = jnp.full((n,), blk, jnp.int32)
        for j in range(blk):
            bi = jnp.minimum(bi, jnp.where(tts[j] == bt, j, blk))
        return bt, jnp.where(bt < jnp.inf, b * blk + bi, -1)

    if nb == 1:
        bt, bi = block(0, tb[0])
    else:
        def body(b, carry):
            t_best, i_best = carry
            bt, bi = block(b, lax.dynamic_index_in_dim(tb, b, keepdims=False))
            better = bt < t_best  # strict: an earlier block keeps a tie
            return jnp.where(better, bt, t_best), jnp.where(better, bi, i_best)

        bt, bi = lax.fori_loop(0, nb, body, (jnp.full((n,), jnp.inf), jnp.full((n,), -1, jnp.int32)))
    # The barycentrics of the winner, recomputed in their own fusion (t stays the one minimised over).
    bt, bi, rs = lax.optimization_barrier((bt, bi, rs))
    hit = bi >= 0
    b1, b2 = _barycentrics(rs, tv[jnp.where(hit, bi, 0)])
    return Hit(t=jnp.where(hit, bt, jnp.inf), tri=bi, b1=jnp.where(hit, b1, 0.0), b2=jnp.where(hit, b2, 0.0))


def _fused_occluded(tv, o, d, t0, t1):
    n = o.shape[0]
    nb, blk, tb = _blocks(tv)
    rs = lax.optimization_barrier(ray_space(o, d))

    def block(blk_tris):
        acc = jnp.zeros((n,), bool)
        for j in range(blk):
            row = blk_tris[j]
            acc = acc | intersect(rs, *[tuple(row[3 * k + i] for i in range(3)) for k in range(3)], t0, t1)[0]
        return acc

    if nb == 1:
        return block(tb[0])
    return lax.fori_loop(0, nb, lambda b, acc: acc | block(lax.dynamic_index_in_dim(tb, b, keepdims=False)),
                         jnp.zeros((n,), bool))


def _ray_chunks(fn, o, d, t_min, t_max):
    """``fn`` on steps of ``_RAYS_MAX`` rays (``lax.map``; one step, which XLA inlines, for small batches)."""
    n = o.shape[0]
    c = min(n, _RAYS_MAX)
    n_pad = -(-n // c) * c
    pad = n_pad - n
    p = lambda a: jnp.concatenate([a, jnp.zeros((pad,) + a.shape[1:], a.dtype)]) if pad else a  # noqa: E731
    xs = (p(o).reshape(-1, c, 3), p(d).reshape(-1, c, 3), p(t_min).reshape(-1, c), p(t_max).reshape(-1, c))
    out = lax.map(lambda x: fn(*x), xs)
    return jax.tree.map(lambda a: a.reshape((n_pad,) + a.shape[2:])[:n], out)


def closest_hit(accel: Accel, o, d, t_min, t_max) -> Hit:
    if _fused_enabled():
        return _ray_chunks(lambda *x: _fused_closest(accel.tris, *x), o, d, t_min, t_max)

    def fn(o, d, t0, t1):
        hit, t, b1, b2 = _all_hits(accel, o, d, t0, t1)
        tt = jnp.where(hit, t, jnp.inf)
        i = jnp.argmin(tt, axis=1).astype(jnp.int32)
        pick = lambda a: jnp.take_along_axis(a, i[:, None], axis=1)[:, 0]  # noqa: E731
        any_hit = pick(hit)
        return Hit(t=jnp.where(any_hit, pick(tt), jnp.inf), tri=jnp.where(any_hit, i, -1),
                   b1=jnp.where(any_hit, pick(b1), 0.0), b2=jnp.where(any_hit, pick(b2), 0.0))

    return _chunked(fn, accel.n_tris, o, d, t_min, t_max)


def occluded(accel: Accel, o, d, t_min, t_max):
    if _fused_enabled():
        return _ray_chunks(lambda *x: _fused_occluded(accel.tris, *x), o, d, t_min, t_max)

    def fn(o, d, t0, t1):
        return jnp.any(_all_hits(accel, o, d, t0, t1)[0], axis=1)

    return _chunked(fn, accel.n_tris, o, d, t_min, t_max)


@register_backend
class BruteBackend(AccelBackend):
    """Every ray against every triangle (tiny scenes); pure JAX, runs everywhere."""

    name = "brute"
    description = "brute force: every ray against every triangle (tiny scenes)"

    @classmethod
    def build(cls, tri_verts, options: AccelOptions, key: str = "", use_cache: bool = True) -> Accel:
        return build(tri_verts, options)

    closest_hit = staticmethod(closest_hit)
    occluded = staticmethod(occluded)
