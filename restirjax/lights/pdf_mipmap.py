"""RTXDI-style PDF mipmap sampler (restir_reference.md §2.2).

RTXDI writes each light's power into mip 0 of a texture at ``ZCurve(i)`` and builds an exact 4:1
mip chain; sampling descends from the 2x2 level, choosing one texel of each 2x2 quad in proportion to
its value.  Because the Z-curve maps the 4 texels of every quad (at every level) to 4 consecutive
indices, the pyramid is a *4-ary sum tree over light indices*: level k, node j sums lights
``[j 4^k, (j + 1) 4^k)``.  We store exactly that tree (one flat array per level, zero-padded to a power
of four) — the same distribution and the same descent as the texture, without 2-D addressing.
``zcurve_to_texel`` / ``texel_to_zcurve`` give the texture coordinates for tests and tools.

One uniform drives the whole descent: at each level it is rescaled into the chosen child's interval
(pbrt's ``SampleDiscrete`` remap), so ``sample(u)`` stays a pure function of one number.
``pmf(i) = power_i / sum(power)`` exactly (mip-0 texel over the total).
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from ..types import pytree_dataclass, static


@pytree_dataclass
class PdfMipmap:
    levels: tuple  # levels[k]: (4^(L-k),) float32 node sums; levels[0] = per-light power (padded)
    total: object  # () float32 sum of all powers (0 -> the sampler returns pmf 0)
    n: int = static(0)  # number of lights
    depth: int = static(0)  # L: 4^L >= n


def _compact_bits(v: np.ndarray) -> np.ndarray:
    v = v & 0x55555555
    v = (v | (v >> 1)) & 0x33333333
    v = (v | (v >> 2)) & 0x0F0F0F0F
    v = (v | (v >> 4)) & 0x00FF00FF
    v = (v | (v >> 8)) & 0x0000FFFF
    return v


def _explode_bits(v: np.ndarray) -> np.ndarray:
    v = v & 0x0000FFFF
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    v = (v | (v << 1)) & 0x55555555
    return v


def zcurve_to_texel(i):
    """Linear light index -> (x, y) texel of RTXDI's Z-curve layout."""
    i = np.asarray(i, np.int64)
    return _compact_bits(i), _compact_bits(i >> 1)


def texel_to_zcurve(x, y):
    return _explode_bits(np.asarray(x, np.int64)) | (_explode_bits(np.asarray(y, np.int64)) << 1)


def build_pdf_mipmap(power) -> PdfMipmap:
    """Build the 4-ary sum tree (host, float64 sums stored as float32) over non-negative powers."""
    p = np.maximum(np.asarray(power, np.float64), 0.0)
    n = len(p)
    depth = 0
    while 4**depth < max(n, 1):
        depth += 1
    lv = [np.zeros(4**depth)]
    lv[0][:n] = p
    for _ in range(depth):
        lv.append(lv[-1].reshape(-1, 4).sum(1))
    return PdfMipmap(levels=tuple(jnp.asarray(a, dtype=jnp.float32) for a in lv),
                     total=jnp.asarray(lv[-1][0], dtype=jnp.float32), n=n, depth=depth)


def sample(mm: PdfMipmap, u):
    """Hierarchical descent from the top; returns (index int32, pmf). pmf 0 if every power is 0."""
    node = jnp.zeros(u.shape, jnp.int32)
    prob = jnp.ones(u.shape, jnp.float32)
    for k in range(mm.depth - 1, -1, -1):  # static unroll over log4(n) levels
        lvl = mm.levels[k]
        base = 4 * node
        s = [lvl[jnp.clip(base + c, 0, lvl.shape[0] - 1)] for c in range(4)]
        tot = s[0] + s[1] + s[2] + s[3]
        safe = jnp.where(tot > 0, tot, 1.0)
        c0 = s[0] / safe
        c1 = c0 + s[1] / safe
        c2 = c1 + s[2] / safe
        pick = (u >= c0).astype(jnp.int32) + (u >= c1) + (u >= c2)
        pick = jnp.where(s[3] > 0, pick, jnp.minimum(pick, 2))  # never step onto zero-weight padding
        pick = jnp.where((s[2] > 0) | (s[3] > 0), pick, jnp.minimum(pick, 1))
        pick = jnp.where(s[1] + s[2] + s[3] > 0, pick, 0)
        lo = jnp.select([pick == 0, pick == 1, pick == 2], [0.0, c0, c1], c2)
        q = jnp.select([pick == 0, pick == 1, pick == 2], [s[0], s[1], s[2]], s[3]) / safe
        u = jnp.clip((u - lo) / jnp.where(q > 0, q, 1.0), 0.0, 1.0 - 2.0**-24)
        prob = prob * jnp.where(tot > 0, q, 0.0)
        node = base + pick
    idx = jnp.clip(node, 0, max(mm.n - 1, 0))
    # The descent's product of child probabilities equals power_i / total up to rounding; return the
    # exact evaluation so that sample() and pmf() agree bit for bit.
    return idx, jnp.where(prob > 0, pmf(mm, idx), 0.0)


def pmf(mm: PdfMipmap, index):
    valid = (index >= 0) & (index < mm.n) & (mm.total > 0)
    p = mm.levels[0][jnp.clip(index, 0, max(mm.n - 1, 0))] / jnp.where(mm.total > 0, mm.total, 1.0)
    return jnp.where(valid, p, 0.0)
