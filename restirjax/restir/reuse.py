"""Temporal and spatial reuse, bias correction and the boiling filter (restir_reference.md §2.6-2.10).

Bias-correction modes at one resampling step over inputs j (the canonical/current pixel and the reused
ones), selected sample y from input s, selection weights ``p_hat_c(y_j) W_j M_j``:

* ``off``:       W = sum w / (p_hat_c(y) sum_j M_j)
* ``basic``:     W = sum w * p_hat_s(y) / (p_hat_c(y) sum_j M_j p_hat_j(y))       (targets at each input's surface)
* ``raytraced``: as basic with p_hat_j(y) <- 0 where y is occluded from surface j (one ray per input)
* ``pairwise``:  Bitterli's pairwise MIS (spatial only; temporal maps it to basic), RTXDI's
  PairwiseStreaming: per pair (i, c) the two weights sum to one; W = sum w / (p_hat_c(y) max(1, k_valid)).

Temporal history is capped relative to the current reservoir: ``M_prev <- min(M_prev, m_cap * M_cur)``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import rayquery, rng
from ..pipeline import Counters
from ..sampling import dot
from . import reservoir as rs
from .bridge import Surface, evaluate, take

N_OFFSETS = 8192
TEMPORAL_TRIES = 9


def neighbor_offsets() -> np.ndarray:
    """RTXDI's spatial offset table: R2 low-discrepancy points inside the unit disk (8192 x 2)."""
    phi2 = 1.0 / 1.3247179572447
    u, v = 0.5, 0.5
    out = []
    while len(out) < N_OFFSETS:
        u = (u + phi2) % 1.0
        v = (v + phi2 * phi2) % 1.0
        if (u - 0.5) ** 2 + (v - 0.5) ** 2 <= 0.25:
            out.append((2 * (u - 0.5), 2 * (v - 0.5)))
    return np.array(out, np.float32)


_OFFSETS = neighbor_offsets()


def _hash_u32(x):
    """A 32-bit integer hash (Jenkins' one-at-a-time finaliser style) of a uint32 array."""
    x = x + (x << 10)
    x = x ^ (x >> 6)
    x = x + (x << 3)
    x = x ^ (x >> 11)
    return x + (x << 15)


def similar(s: Surface, o: Surface, p):
    """RTXDI_IsValidNeighbor: normal and relative-depth tests (depth threshold <= 0 disables it)."""
    n_ok = dot(s.n, o.n) >= p.normal_threshold
    d_ok = (jnp.abs(s.depth - o.depth) <= p.depth_threshold * jnp.maximum(s.depth, o.depth)) | (p.depth_threshold <= 0)
    return o.hit & s.hit & n_ok & d_ok


def _pix(idx, width):
    return idx % width, idx // width


def _reflect(c, size):
    """Reflect a pixel coordinate across the image edges (RAB_ClampSamplePositionIntoView)."""
    c = jnp.where(c < 0, -c - 1, c)
    c = jnp.where(c >= size, 2 * size - c - 1, c)
    return jnp.clip(c, 0, size - 1)


def _eval_at(scene, accel, s: Surface, light, uv, raytraced: bool, qr=None):
    """Target of (light, uv) at surface s, times visibility from s when ``raytraced`` (the cache ``qr`` may
    answer it: stage ``bias``, binary).  Returns (p_hat, ``rayquery.VisAnswer`` or None)."""
    _, ph, ls, live = evaluate(scene, s, light, uv)
    if not raytraced:
        return ph, None
    ans = rayquery.shadow_cached(qr, "bias", 0, accel, scene, s.x, s.n, light, ls.wi, ls.dist, live)
    return jnp.where(ans.visible, ph, 0.0), ans


def temporal(scene, accel, st, p, cur: rs.Reservoir, s: Surface, prev: rs.Reservoir, prev_s: Surface,
             prev_xy, prev_depth, screen, seed, frame, qr=None):
    """Temporal resampling of ``cur`` with the previous frame's reservoir at the reprojected pixel.

    ``prev_xy (N, 2) int32``: reprojected pixel (x, y) of each current surface in the previous frame
    (-1 if it falls outside); ``prev_depth``: the current point's distance from the previous camera.
    ``qr``: the frame's visibility cache (may answer the RayTraced bias correction's ray, stage ``bias``).
    Returns (reservoir, ``Counters`` of its shadow rays, the bias ray's ``rayquery.VisAnswer`` or None).
    """
    width, height = screen.width, screen.height
    n = cur.light.shape[0]
    u = rng.uniform(rng.RESTIR_TEMPORAL_TRIES, seed, frame, (TEMPORAL_TRIES, n, 2))
    # All 9 tries at once (try 0: the reprojected pixel; then int((u - 0.5) * 4) offsets: mostly -1..1).
    off = ((u - 0.5) * 4).astype(jnp.int32).at[0].set(0)
    base = prev_xy
    if st.permutation_sampling:
        # RTXDI_ApplyPermutationSampling: a per-frame permutation of pixels inside 4x4 blocks
        # (p <- ((p + o) xor 3) - o per axis) that decorrelates the temporal history.
        r = _hash_u32(jnp.asarray(frame, jnp.uint32))
        o = jnp.stack([(r & 3).astype(jnp.int32), ((r >> 2) & 3).astype(jnp.int32)])
        base = jnp.where(prev_xy >= 0, ((prev_xy + o[None]) ^ 3) - o[None], prev_xy)
    cx = jnp.concatenate([base[None, :, 0], prev_xy[None, :, 0] + off[1:, :, 0]])
    cy = jnp.concatenate([base[None, :, 1], prev_xy[None, :, 1] + off[1:, :, 1]])
    inside = (cx >= 0) & (cx < width) & (cy >= 0) & (cy < height) & (prev_xy[None, :, 0] >= 0) & s.hit[None]
    q = (jnp.clip(cy, 0, height - 1) * width + jnp.clip(cx, 0, width - 1)).reshape(-1)
    expect = jax.tree.map(lambda a: jnp.tile(a, (TEMPORAL_TRIES,) + (1,) * (a.ndim - 1)), s.replace(depth=prev_depth))
    ok = (similar(expect, take(prev_s, q), p).reshape(TEMPORAL_TRIES, n)) & inside
    first = jnp.argmax(ok, axis=0)
    found = jnp.any(ok, axis=0)
    sel = jnp.take_along_axis(q.reshape(TEMPORAL_TRIES, n), first[None], axis=0)[0]
    ps = take(prev_s, sel)
    pr = rs.sanitize(jax.tree.map(lambda a: a[sel], prev))
    pr = pr.replace(M=jnp.where(found, jnp.minimum(pr.M, p.m_cap * cur.M), 0.0), age=pr.age + 1)
    pr = pr.replace(light=jnp.where(found, pr.light, -1))

    ph_cur = evaluate(scene, s, pr.light, pr.uv)[1]
    u_sel = rng.uniform(rng.RESTIR_TEMPORAL_SELECT, seed, frame, (n,))
    state = rs.combine(rs.empty(n), cur, cur.p_hat, jnp.full((n,), 0.5))
    state, from_prev = rs.combine(state, pr, ph_cur, u_sel, return_take=True)
    ans = None
    if st.bias_temporal == "off":
        out = rs.finalize(state, 1.0, state.M)
    else:
        # Basic / RayTraced: p_hat of the selected sample at the previous surface (visibility-tested for
        # raytraced; the current domain is the canonical one and is not).
        ph_prev, ans = _eval_at(scene, accel, ps, jnp.where(found, state.light, -1), state.uv,
                                st.bias_temporal == "raytraced", qr)
        pi = jnp.where(from_prev, ph_prev, state.p_hat)
        pi_sum = state.p_hat * cur.M + ph_prev * pr.M
        out = rs.finalize(state, pi, pi_sum)
    return out, (ans.counters if ans is not None else Counters.zeros()), ans


def boiling_filter(r: rs.Reservoir, strength, screen, group: int):
    """Discard reservoirs whose W exceeds mean_nonzero(W) * (10 / strength - 9) in their group x group tile."""
    width, height = screen.width, screen.height
    gh, gw = -(-height // group), -(-width // group)
    W = r.W.reshape(height, width)
    Wp = jnp.pad(W, ((0, gh * group - height), (0, gw * group - width)))
    tiles = Wp.reshape(gh, group, gw, group)
    cnt = jnp.sum(tiles > 0, axis=(1, 3))
    mean = jnp.sum(tiles, axis=(1, 3)) / jnp.maximum(cnt, 1)
    thr = mean * (10.0 / jnp.clip(strength, 1e-6, 1.0) - 9.0)
    thr_px = jnp.repeat(jnp.repeat(thr, group, 0), group, 1)[:height, :width].reshape(-1)
    drop = (strength > 0) & (r.W > thr_px)
    return rs.discard(r, drop)


def dynamic_scan(step, carry, xs, n_active):
    """``lax.scan(step, carry, xs)`` over only the first ``n_active`` (traced) rows of ``xs``.

    Loops sized by a static capacity but a traced count (spatial samples, pool draws) cost only the
    rows in use: a ``fori_loop`` with a traced trip count; ``step`` returns (carry, None).
    """
    def body(i, c):
        return step(c, jax.tree.map(lambda a: a[i], xs))[0]
    return jax.lax.fori_loop(0, n_active, body, carry), None


def _pairwise_weight(a, b, ma, mb):
    d = ma * a + mb * b
    return jnp.where(d > 0, ma * a / jnp.where(d > 0, d, 1.0), 0.0)


def _m_factor(q0, q1):
    """RTXDI_MFactor: 1 if q0 <= 0 else clamp(min(q1 / q0, 1)^8, 0, 1)."""
    r = jnp.minimum(q1 / jnp.where(q0 > 0, q0, 1.0), 1.0)
    return jnp.where(q0 > 0, jnp.clip(r**8, 0.0, 1.0), 1.0)


def spatial_pass(scene, accel, st, p, res: rs.Reservoir, s: Surface, screen, key):
    """One spatial resampling pass over the whole image (every pixel is a centre).  Returns (reservoir,
    shadow rays traced).

    ``key``: this pass's key (``rng.RESTIR_SPATIAL_PASS``, one draw per iteration)."""
    width, height = screen.width, screen.height
    n = res.light.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    px, py = _pix(idx, width)
    kmax = st.max_spatial_samples
    k = jnp.where(res.M < p.m_cap, jnp.maximum(p.disocclusion_boost, p.spatial_samples), p.spatial_samples)
    k = jnp.clip(k, 0, kmax)
    u = jax.random.uniform(key, (kmax + 2, n))
    start = (u[0] * N_OFFSETS).astype(jnp.int32) % N_OFFSETS
    center = rs.sanitize(res)

    # Neighbour pixels and their validity, all kmax at once: (kmax, N).
    slot = jnp.arange(kmax, dtype=jnp.int32)[:, None]
    o = jnp.asarray(_OFFSETS)[(start[None] + slot) % N_OFFSETS]
    qx = _reflect(px[None] + (o[..., 0] * p.spatial_radius).astype(jnp.int32), width)
    qy = _reflect(py[None] + (o[..., 1] * p.spatial_radius).astype(jnp.int32), height)
    nb_q = qy * width + qx
    tiled = jax.tree.map(lambda a: jnp.tile(a, (kmax,) + (1,) * (a.ndim - 1)), s)
    nb_ok = (similar(tiled, take(s, nb_q.reshape(-1)), p).reshape(kmax, n) & (slot < k[None])
             & (nb_q != idx[None]))
    gather = lambda q: rs.sanitize(jax.tree.map(lambda a: a[q], res))  # noqa: E731
    u_nb = u[2:]

    if st.bias_spatial == "pairwise":
        # Count only neighbours that add a canonical term (M > 0): restir_reference.md §2.9 pitfall.
        nb_ok = nb_ok & (res.M[nb_q] > 0)
        kf = jnp.maximum(jnp.sum(nb_ok, axis=0).astype(jnp.float32), 1.0)
        ph_c_yc = center.p_hat

        def pw_step(carry, xs):
            state, canonical_w = carry
            q, ok, uu = xs
            nr = gather(q)
            ns = take(s, q)
            ph_c_yi = evaluate(scene, s, nr.light, nr.uv)[1]  # neighbour sample at the centre
            ph_i_yi = evaluate(scene, ns, nr.light, nr.uv)[1]  # neighbour sample at its own surface
            ph_i_yc = evaluate(scene, ns, center.light, center.uv)[1]  # centre sample at the neighbour
            w0 = _pairwise_weight(ph_i_yi, ph_c_yi, kf * nr.M, center.M)
            w1 = _pairwise_weight(ph_i_yc, ph_c_yc, kf * nr.M, center.M)
            mf = jnp.minimum(_m_factor(ph_i_yi, ph_c_yi), _m_factor(ph_i_yc, ph_c_yc))
            state = rs.combine(state, nr.replace(light=jnp.where(ok, nr.light, -1)), ph_c_yi, uu,
                               weight=ph_c_yi * nr.W * w0, m_add=jnp.where(ok, nr.M * mf, 0.0))
            return (state, canonical_w + jnp.where(ok, 1.0 - w1, 0.0)), None

        (state, canonical_w), _ = dynamic_scan(pw_step, (rs.empty(n), jnp.zeros((n,))), (nb_q, nb_ok, u_nb), jnp.max(k))
        canonical_w = jnp.where(jnp.any(nb_ok, axis=0), canonical_w, 1.0)
        state = rs.combine(state, center, ph_c_yc, u[1], weight=ph_c_yc * center.W * canonical_w, m_add=center.M)
        return rs.finalize(state, 1.0, kf), jnp.int32(0)

    def sel_step(carry, xs):
        state, src = carry
        q, ok, uu, i = xs
        nr = gather(q)
        nr = nr.replace(light=jnp.where(ok, nr.light, -1), M=jnp.where(ok, nr.M, 0.0))
        ph = evaluate(scene, s, nr.light, nr.uv)[1]
        state, took = rs.combine(state, nr, ph, uu, return_take=True)
        return (state, jnp.where(took, i, src)), None

    state0 = rs.combine(rs.empty(n), center, center.p_hat, jnp.full((n,), 0.5))
    (state, src), _ = dynamic_scan(sel_step, (state0, jnp.full((n,), -1, jnp.int32)),
                                   (nb_q, nb_ok, u_nb, jnp.arange(kmax, dtype=jnp.int32)), jnp.max(k))
    if st.bias_spatial == "off":
        return rs.finalize(state, 1.0, state.M), jnp.int32(0)
    raytraced = st.bias_spatial == "raytraced"

    def mis_step(carry, xs):
        pi, pi_sum, rays = carry
        q, ok, i = xs
        # (the visibility cache does not answer the spatial passes' bias rays: they are always traced)
        ph_i, a_i = _eval_at(scene, accel, take(s, q), jnp.where(ok, state.light, -1), state.uv, raytraced)
        r_i = a_i.rays if a_i is not None else jnp.int32(0)
        pi = jnp.where(src == i, ph_i, pi)
        pi_sum = pi_sum + jnp.where(ok, ph_i * res.M[q], 0.0)
        return (pi, pi_sum, rays + r_i), None

    (pi, pi_sum, rays), _ = dynamic_scan(mis_step, (state.p_hat, state.p_hat * center.M, jnp.int32(0)),
                                         (nb_q, nb_ok, jnp.arange(kmax, dtype=jnp.int32)), jnp.max(k))
    return rs.finalize(state, pi, pi_sum), rays


def spatial(scene, accel, st, p, res: rs.Reservoir, s: Surface, screen, seed, frame):
    """``spatial_iterations`` ping-pong passes (traced count, static capacity)."""
    def body(it, carry):
        r, rays = carry
        key = rng.key(rng.RESTIR_SPATIAL_PASS, seed, frame, it, bound=st.max_spatial_iterations)
        r2, n = spatial_pass(scene, accel, st, p, r, s, screen, key)
        return r2, rays + n

    n_it = jnp.clip(p.spatial_iterations, 0, st.max_spatial_iterations)
    r, rays = jax.lax.fori_loop(0, n_it, body, (res, jnp.int32(0)))
    return r, rays


__all__ = ["boiling_filter", "neighbor_offsets", "similar", "spatial", "spatial_pass", "temporal"]
