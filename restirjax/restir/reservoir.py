"""Reservoirs and their three primitives: ``stream``, ``combine``, ``finalize`` (pure functions).

Structure of arrays over N pixels (restir_reference.md §1.2, RTXDI ``Reservoir.hlsli``):

| field  | meaning                                                                          |
|--------|----------------------------------------------------------------------------------|
| light  | int32 light index of the kept sample, -1 = empty                                 |
| uv     | (N, 2) primary sample of the point on the light (re-mapped at every consumer)    |
| w_sum  | running sum of resampling weights (streaming only; ``finalize`` leaves it alone) |
| W      | unbiased contribution weight (valid after ``finalize``)                          |
| p_hat  | target value of the kept sample at the owner's surface                           |
| M      | confidence (float: pairwise MIS makes it fractional)                             |
| age    | frames since the kept sample was drawn                                           |

Weights follow RTXDI: target ``p_hat = lum(L f cos) / pdf_omega`` lives in (light, uv) space, so
the source pdf of a candidate is its light-selection probability and ``W`` is in that measure.
Bitterli et al. 2020, Alg. 3 (stream), Alg. 4 (combine), Eq. 6 (finalize).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..types import pytree_dataclass


@pytree_dataclass
class Reservoir:
    light: jax.Array  # (N,) int32
    uv: jax.Array  # (N, 2)
    w_sum: jax.Array  # (N,)
    W: jax.Array  # (N,)
    p_hat: jax.Array  # (N,)
    M: jax.Array  # (N,)
    age: jax.Array  # (N,) int32

    @property
    def valid(self):
        return self.light >= 0


def empty(n: int) -> Reservoir:
    z = jnp.zeros((n,), jnp.float32)
    return Reservoir(light=jnp.full((n,), -1, jnp.int32), uv=jnp.zeros((n, 2), jnp.float32), w_sum=z, W=z,
                     p_hat=z, M=z, age=jnp.zeros((n,), jnp.int32))


def stream(r: Reservoir, light, uv, p_hat, inv_source_pdf, u, m_add=1.0) -> Reservoir:
    """Stream one candidate (Alg. 3): w = p_hat / q; keep it with probability w / w_sum (strict <)."""
    w = jnp.where((light >= 0) & (p_hat > 0) & (inv_source_pdf > 0), p_hat * inv_source_pdf, 0.0)
    w = jnp.where(jnp.isfinite(w), w, 0.0)
    w_sum = r.w_sum + w
    take = u * w_sum < w
    return Reservoir(light=jnp.where(take, light, r.light), uv=jnp.where(take[:, None], uv, r.uv),
                     w_sum=w_sum, W=r.W, p_hat=jnp.where(take, p_hat, r.p_hat), M=r.M + m_add,
                     age=jnp.where(take, 0, r.age))


def combine(r: Reservoir, q: Reservoir, p_hat_dst, u, weight=None, m_add=None, return_take=False):
    """Resample finalized reservoir ``q`` into ``r`` at the destination surface (Alg. 4).

    ``p_hat_dst``: target of q's sample at the destination.  Selection weight
    ``p_hat_dst * W_q * M_q`` (or ``weight`` when given, e.g. pairwise MIS).  M adds q.M (or
    ``m_add``).  ``return_take``: also return the mask of lanes whose sample came from q.
    """
    ok = q.valid & (p_hat_dst > 0) & (q.W > 0)
    w = p_hat_dst * q.W * q.M if weight is None else weight
    w = jnp.where(ok & jnp.isfinite(w), w, 0.0)
    w_sum = r.w_sum + w
    take = (u * w_sum < w) & (w > 0)
    out = Reservoir(light=jnp.where(take, q.light, r.light), uv=jnp.where(take[:, None], q.uv, r.uv),
                    w_sum=w_sum, W=r.W, p_hat=jnp.where(take, p_hat_dst, r.p_hat),
                    M=r.M + (q.M if m_add is None else m_add), age=jnp.where(take, q.age, r.age))
    return (out, take) if return_take else out


def finalize(r: Reservoir, num, den) -> Reservoir:
    """W = w_sum * num / (p_hat * den), and 0 where the denominator is 0 (RTXDI FinalizeResampling)."""
    d = r.p_hat * den
    ok = (d > 0) & r.valid
    W = jnp.where(ok, r.w_sum * num / jnp.where(ok, d, 1.0), 0.0)
    W = jnp.where(jnp.isfinite(W), W, 0.0)
    return r.replace(W=W, light=jnp.where(W > 0, r.light, -1))


def sanitize(r: Reservoir) -> Reservoir:
    """Reservoirs read back with non-finite or negative weights become empty (RTXDI's unpack rule)."""
    bad = ~(jnp.isfinite(r.W) & (r.W >= 0) & jnp.isfinite(r.M) & (r.M >= 0) & jnp.isfinite(r.p_hat))
    e = empty(r.light.shape[0])
    return jax.tree.map(lambda a, b: jnp.where(bad.reshape(bad.shape + (1,) * (a.ndim - 1)), b, a), r, e)


def discard(r: Reservoir, mask) -> Reservoir:
    """Drop the sample where ``mask`` (visibility discard): light -1, W 0, M kept."""
    return r.replace(light=jnp.where(mask, -1, r.light), W=jnp.where(mask, 0.0, r.W))
