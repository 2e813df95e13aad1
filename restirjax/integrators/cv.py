"""The per-cell radiance control variate of ``pt`` (pathtracing.md §3.4, CV-L; ``pt.cv.mode``).

At a path vertex x_j, j >= ``pt.cv.start``, let R̂ be everything the path collects from x_j on divided by beta_j
(x_j's D and E terms and every deeper vertex's; the emission x_j shows the previous vertex is collected exactly
there).  With the cell mean g of R̂ (RGB) and B ~ Bernoulli(q):

    R̂' = alpha g + (B / q) (R̂ - alpha g)

so the vertex adds beta_j alpha g (1 - B / q) to the pixel and the path goes on with beta_j B / q; B = 0 ends the
lane at x_j (no NEE there, no further rays).  E[R̂'] = E[R̂] for any g independent of the path's random numbers,
which holds because every reader sees the cells of earlier frames only (the frame's records land in the next
state).  q = 1 while the cell holds fewer than ``pt.cv.n_min`` samples, else clip(kappa rho, ``pt.cv.q_min``, 1).  The
spec's rho (``pt.cv.q_rule = cell``) is rho_c = sqrt(m2 / n) / lum(g), the cell's relative RMS residual; measured on
cornell_3al 32² and sponza_proxy 64² (b = 4, 48 frames) its median is 1.0 and 2.0, so q = 1 almost everywhere and the
CV ended 0.15 % and 0 % of the lanes.  The default (``pixel``, our definition) is ADRRS's efficiency-optimal
survival with the residual in place of the radiance: rho = |beta_j| RMS(R̂ - alpha g) / I, I the pixel's current
estimate (what the path has collected plus beta_j alpha g); it ended 4-36 % of the lanes there (``survival``).  alpha = 0 is ordinary Russian roulette; q_min = 1 reproduces the no-CV image.  ``biased_terminate``
(a labelled failed-approach candidate, SHaRC's query rule / NRC's termination): R̂' = g, the lane ends, wherever
the cell is trusted (n >= n_min) and the path spread a_j (``restir/levels.py``'s pdf-rule spread, unscaled)
exceeds the cell size.

Cells (our definition: SHaRC's camera-distance voxel, so that the CV needs neither the pool nor its level rule):
x_j's cell is its hash-grid cell at the level of ``pt.cv.footprint_px`` pixels at |x_j - eye|, keyed with the
normal octant (``hashgrid.normal_tag``), in a table of ``pt.cv.cells`` buckets (static): key, count n, mean RGB,
m2 of luminance (24 B).  A lane of the frame's Bayer phase (``pt.cv.bayer_n``) records (cell, L_rec, beta_rec) at
its first vertex >= cv.start where it goes on (L_rec, beta_rec: its radiance sum and throughput just after the
CV term, beta_rec including 1 / q); after the loop R̂ = (L_final - L_rec) / beta_rec.  ``update`` merges one
frame's records into the cells (Chan's parallel mean / M2), deterministic and independent of lane order: records
are sorted by bucket (ties by pixel) and summed by a segmented scan; counts saturate at ``pt.cv.m_cap``
(forgetting: m2 is scaled with n).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ..restir import hashgrid, levels
from ..sampling import luminance, safe_div
from ..types import pytree_dataclass

MODES = ("off", "rad", "biased_terminate")
Q_RULES = ("cell", "pixel")  # pt.cv.q_rule


@pytree_dataclass
class Cells:
    """The radiance cells: an open table of ``capacity`` buckets (one hash probe, claim by the largest key)."""

    key: jax.Array  # (C,) uint32 checksum of the owner cell, 0 = empty
    n: jax.Array  # (C,) f32 samples merged (saturates at cv.m_cap)
    mean: jax.Array  # (C, 3) f32 mean of R̂
    m2: jax.Array  # (C,) f32 sum of squared deviations of lum(R̂) from the mean's luminance

    @property
    def capacity(self) -> int:
        return self.key.shape[0]


def empty(capacity: int) -> Cells:
    c = int(capacity)
    if c < 1 or c & (c - 1):
        raise ValueError(f"pt.cv.cells={c} must be a power of two >= 1")
    z = jnp.zeros((c,), jnp.float32)
    return Cells(key=jnp.zeros((c,), jnp.uint32), n=z, mean=jnp.zeros((c, 3), jnp.float32), m2=z)


@pytree_dataclass
class CVView:
    """What the loop's CV reads: the previous frames' cells, this frame's camera, the image height (static) and
    the frame's Bayer-phase writer pixels ((N,) bool)."""

    cells: Cells
    cam: Any
    writers: Any
    height: int = dataclasses.field(default=0, metadata={"static": True})


def cell_of(scene, cv: CVView, x, n, footprint_px):
    """x's cell: (bucket, checksum, found, cell size) at the level of ``footprint_px`` pixels at |x - eye|."""
    base = levels.base_size(scene)
    s = footprint_px * hashgrid.pixel_size(cv.cam, jnp.linalg.norm(x - cv.cam.origin, axis=-1), cv.height)
    lv = levels.level(s, base, 0.0)
    bucket, check, found = hashgrid.lookup(cv.cells.key, x, lv, base, hashgrid.normal_tag(n))
    return bucket, check, found, hashgrid.cell_size(lv, base)


def survival(cells: Cells, bucket, found, p, rule: str = "pixel", beta=None, L_path=None):
    """(g, q, trusted) of each lane's cell: the cell mean (0 where not found), the CV's survival probability
    (1 where untrusted) and whether the cell holds >= cv.n_min samples.

    ``rule`` (``pt.cv.q_rule``): ``cell`` -- q = clip(kappa rho_c, q_min, 1), rho_c = sqrt(m2 / n) / lum(g) (the
    spec's); ``pixel`` -- q = clip(kappa lum(beta) sqrt(E_c[(lum R̂ - alpha lum g)^2]) / lum(I), q_min, 1), the
    residual this vertex would add in units of the pixel's current estimate I = L_path + beta alpha g (the
    efficiency-optimal survival of ADRRS, Vorba & Křivánek 2016, with the residual in place of the radiance; our
    definition).  q may depend on anything of the path's prefix: E[B / q | prefix] = 1 keeps it unbiased."""
    n = jnp.where(found, cells.n[bucket], 0.0)
    g = jnp.where(found[:, None], cells.mean[bucket], 0.0)
    trusted = found & (n >= jnp.asarray(p.cv_n_min, jnp.float32))
    lum_g = luminance(g)
    var = safe_div(jnp.where(found, cells.m2[bucket], 0.0), n)
    kappa, q_min = jnp.asarray(p.cv_kappa, jnp.float32), jnp.asarray(p.cv_q_min, jnp.float32)
    if rule == "pixel":
        alpha = jnp.asarray(p.cv_alpha, jnp.float32)
        rms = jnp.sqrt(var + ((1.0 - alpha) * lum_g) ** 2)  # E[(R̂ - alpha g)^2] in luminance
        lum_b = luminance(beta)
        I = luminance(L_path) + lum_b * alpha * lum_g
        rho = jnp.where(I > 0, lum_b * rms / jnp.where(I > 0, I, 1.0), jnp.inf)
    else:
        rho = jnp.where(lum_g > 0, jnp.sqrt(var) / jnp.where(lum_g > 0, lum_g, 1.0), jnp.inf)
    q = jnp.clip(kappa * rho, q_min, 1.0)
    q = jnp.where(trusted & jnp.isfinite(rho), q, 1.0)
    return g, q, trusted


def _segment_totals(seg_start, vals):
    """Inclusive segmented sums along axis 0 (``seg_start``: (M,) bool, True at each segment's first row); the
    last row of a segment holds its total.  A fixed-shape scan: deterministic on every backend."""

    def op(a, b):
        fa, va = a
        fb, vb = b
        return fa | fb, jnp.where(fb.reshape(fb.shape + (1,) * (vb.ndim - fb.ndim)), vb, va + vb)

    return jax.lax.associative_scan(op, (seg_start, vals))[1]


def update(cells: Cells, bucket, check, valid, R, pix, m_cap):
    """Merge one frame's records (lanes ``valid``: bucket, checksum, R̂ (M, 3); ``pix``: the lane's pixel, the tie
    order) into the cells.  New keys claim empty buckets (``hashgrid.claim``); a record whose bucket another cell
    owns is dropped.  Returns (cells, dropped records)."""
    cap = cells.capacity
    keys = hashgrid.claim(cells.key, bucket, check, valid)
    owned = keys[bucket] == check
    dropped = jnp.sum(valid & ~owned).astype(jnp.int32)
    ok = valid & owned
    R = jnp.where(ok[:, None] & jnp.isfinite(R), R, 0.0)
    ok = ok & jnp.all(jnp.isfinite(R), axis=-1)
    b = jnp.where(ok, bucket, cap)  # invalid rows sort last, into a dropped segment
    order = jnp.lexsort((pix, b))
    bs, Rs = b[order], R[order]
    start = jnp.concatenate([jnp.ones((1,), bool), bs[1:] != bs[:-1]])
    last = jnp.concatenate([bs[1:] != bs[:-1], jnp.ones((1,), bool)])
    ones = jnp.ones(bs.shape, jnp.float32)
    tot = _segment_totals(start, jnp.concatenate([ones[:, None], Rs], axis=-1))
    n_b = tot[:, 0]
    mean_b = tot[:, 1:] / jnp.maximum(n_b, 1.0)[:, None]
    # second pass: each row's deviation from its segment's mean (the segment's last row holds the total)
    seg_id = jnp.cumsum(start) - 1
    last_row = jnp.zeros(bs.shape, jnp.int32).at[jnp.where(last, seg_id, bs.shape[0])].set(
        jnp.arange(bs.shape[0], dtype=jnp.int32), mode="drop")
    mean_row = mean_b[last_row[seg_id]]
    m2_b = _segment_totals(start, (luminance(Rs) - luminance(mean_row)) ** 2)
    # merge at each segment's last row (one row per touched cell: O(records), then one unique scatter per array)
    dst = jnp.where(last & (bs < cap), bs, cap)
    bk = jnp.minimum(bs, cap - 1)  # (claims take empty buckets only, whose n, mean and m2 are 0)
    n_a, mean_a, m2_a = cells.n[bk], cells.mean[bk], cells.m2[bk]
    n = n_a + n_b
    delta = mean_b - mean_a
    w = safe_div(n_b, n)
    mean = mean_a + delta * w[:, None]
    m2 = m2_a + m2_b + luminance(delta) ** 2 * n_a * w
    cap_n = jnp.asarray(m_cap, jnp.float32)
    scale = jnp.where(n > cap_n, cap_n / jnp.maximum(n, 1.0), 1.0)  # forgetting: keep the variance, cap the count
    return Cells(key=keys, n=cells.n.at[dst].set(n * scale, mode="drop"),
                 mean=cells.mean.at[dst].set(mean, mode="drop"), m2=cells.m2.at[dst].set(m2 * scale, mode="drop")), dropped


def auto_cells(width: int, height: int) -> int:
    """``pt.cv.cells = 0``: the power of two >= half the pixel count, at least 1024 (2^20 at 1920x1080)."""
    return max(1024, 1 << int(max(width * height // 2, 1) - 1).bit_length())


__all__ = ["Cells", "CVView", "MODES", "Q_RULES", "auto_cells", "cell_of", "empty", "survival", "update"]
