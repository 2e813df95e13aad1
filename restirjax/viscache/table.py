"""The visibility-cache table: pure functions on a static-capacity open-addressing SoA table.

Spec: ``../shared/docs/viscache.md`` §1.3–1.6.  A key is a 32-bit checksum ``chk`` (0 = empty) with a
32-bit home hash ``h``; its probe window is the slots ``(h + j) & (C - 1)``, ``j < J``.  Per slot:
decayed sums ``S`` = Σ w·V and ``N`` = Σ w over traced observations, ``t_dis`` (the last frame with an
observation contrary to the key's majority; ``NEVER`` if none), and with ``gate_stats`` the receiver
moments ``U``, ``Y`` and the light-split sums ``S1``, ``N1``.

- ``lookup(keys, h, chk, J)``: the slot holding each lane's key (``C`` = miss).
- ``decide(table, slot, hit, p, vc, frame)``: the trust decision of each lane's key against the
  frame-start table only (``Decision``).
- ``update(table, rec, p, vc, frame)``: one frame's update from all lane records (claim, integer
  segment sums, decay, accelerated decay, accumulate, evict).  Nothing depends on the order of the
  lanes or of a scatter: every per-slot sum is an int32 scatter-add (exact, order-free) and the claim
  is a scatter-max, so the table is bit-reproducible on every backend.

The synthetic tests call these with identity addressing (``h`` = the slot, ``chk`` = slot + 1).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..types import pytree_dataclass

NEVER = -(2**31)  # t_dis of a history-unanimous key
U_SCALE = 256  # receiver offsets u are quantised to 1/256 of a cell, clipped to [-128, 127]


@pytree_dataclass
class Table:
    key: jax.Array  # (C,) uint32 checksum of the owner, 0 = empty
    S: jax.Array  # (C,) f32 decayed sum of w V
    N: jax.Array  # (C,) f32 decayed sum of w
    t_dis: jax.Array  # (C,) int32 last frame of an observation contrary to the majority (NEVER: none)
    margin: jax.Array  # () f32 running min over decisions of min(mu, 1 - mu) at booted mixed keys (inf: none)
    U: jax.Array | None = None  # (C, 3) f32 decayed sum of u (gate_stats)
    Y: jax.Array | None = None  # (C, 3) f32 decayed sum of V u
    S1: jax.Array | None = None  # (C,) f32 decayed S of observations with light-split bit 1
    N1: jax.Array | None = None  # (C,) f32 decayed N of those
    trusted_prev: jax.Array | None = None  # (C,) int8 (diagnostics): the key's trust when last decided

    @property
    def capacity(self) -> int:
        return self.key.shape[0]


def empty(capacity: int, gate_stats: bool = True, diagnostics: bool = False) -> Table:
    c = int(capacity)
    if c < 1 or c & (c - 1):
        raise ValueError(f"viscache table capacity {c} must be a power of two >= 1")
    z = jnp.zeros((c,), jnp.float32)
    t = Table(key=jnp.zeros((c,), jnp.uint32), S=z, N=z, t_dis=jnp.full((c,), NEVER, jnp.int32),
              margin=jnp.asarray(jnp.inf, jnp.float32))
    if gate_stats:
        z3 = jnp.zeros((c, 3), jnp.float32)
        t = t.replace(U=z3, Y=z3, S1=z, N1=z)
    if diagnostics:
        t = t.replace(trusted_prev=jnp.zeros((c,), jnp.int8))
    return t


def nbytes(t: Table) -> int:
    """Bytes the table holds on the device."""
    return int(sum(a.size * a.dtype.itemsize for a in jax.tree.leaves(t)))


def probe(h, j: int, capacity: int):
    """Slot ``b_j = (h + j) & (C - 1)`` (int32)."""
    return ((h + jnp.uint32(j)) & jnp.uint32(capacity - 1)).astype(jnp.int32)


def lookup(keys, h, chk, J: int):
    """``(slot, hit)``: the first slot of each lane's probe window holding its checksum (``C`` on a miss)."""
    C = keys.shape[0]
    slot = jnp.full(h.shape, C, jnp.int32)
    for j in range(min(J, C)):
        b = probe(h, j, C)
        slot = jnp.where((slot == C) & (keys[b] == chk), b, slot)
    return slot, slot < C


# ---------------------------------------------------------------------------------------------------
# Trust decision (§1.6)


@pytree_dataclass
class Decision:
    trusted: jax.Array  # (Q,) bool: hit, N > 0, N >= ct, in the band, every gate passed
    vis: jax.Array  # (Q,) bool: the verdict of a trusted key (True: visible, False: occluded)
    mu: jax.Array  # (Q,) f32 S / N (0 on a miss)
    N: jax.Array  # (Q,) f32 (0 on a miss)
    booted: jax.Array  # (Q,) bool: hit, N > 0 and N >= ct
    margin: jax.Array  # (Q,) f32 min(mu, 1 - mu) at booted keys with a disagreement in their history; inf elsewhere


def wilson_bounds(mu, n, z):
    """Wilson score interval (lower, upper) of a proportion ``mu`` over ``n`` observations."""
    z2n = z * z / jnp.maximum(n, 1e-30)
    c = (mu + 0.5 * z2n) / (1.0 + z2n)
    h = z / (1.0 + z2n) * jnp.sqrt(jnp.maximum(mu * (1.0 - mu), 0.0) / jnp.maximum(n, 1e-30)
                                    + z2n / jnp.maximum(4.0 * n, 1e-30))
    return c - h, c + h


def band(mu, n, p, wilson: bool):
    """``(vis, occ)`` of the band test on (mu, n): vt mode (vis if mu >= 1 - vt, else occ if mu <= vt) or
    the Wilson band (vis if LB > 1 - eps, occ if UB < eps)."""
    if wilson:
        lo, hi = wilson_bounds(mu, n, p.wilson_z)
        vis = lo > 1.0 - p.wilson_eps
        occ = (~vis) & (hi < p.wilson_eps)
    else:
        vis = mu >= 1.0 - p.vt
        occ = (~vis) & (mu <= p.vt)
    return vis, occ


def _cat(vis, occ):
    return jnp.where(vis, 1, jnp.where(occ, 2, 0)).astype(jnp.int32)


def decide(t: Table, slot, hit, p, vc, frame) -> Decision:
    """The trust decision of each lane's key (``slot``/``hit`` from ``lookup``) against ``t`` (the frame's
    start table).  All lanes of a key get the same decision."""
    C = t.capacity
    b = jnp.minimum(slot, C - 1)
    S = jnp.where(hit, t.S[b], 0.0)
    N = jnp.where(hit, t.N[b], 0.0)
    mu = jnp.where(N > 0, S / jnp.where(N > 0, N, 1.0), 0.0)
    booted = hit & (N > 0) & (N >= p.ct)
    vis, occ = band(mu, N, p, vc.wilson)
    ok = vis | occ
    t_dis = t.t_dis[b]
    mixed = t_dis != NEVER
    if not vc.wilson:
        ok = ok & (jnp.sqrt(jnp.maximum(mu * (1.0 - mu), 0.0) / jnp.where(N > 0, N, 1.0)) <= p.se)
    f = jnp.asarray(frame, jnp.int32)
    ok = ok & ((p.fd == 0) | ~mixed | (f - t_dis > p.fd))
    if vc.gate_stats:
        Nn = jnp.where(N > 0, N, 1.0)
        G = (4.0 / U_SCALE) * jnp.max(jnp.abs(t.Y[b] - mu[:, None] * t.U[b]), axis=-1) / Nn
        ok = ok & ((p.cwf >= 1.0) | (G <= p.cwf))
        N1 = t.N1[b]
        S1 = t.S1[b]
        N0, S0 = N - N1, S - S1
        mu0 = S0 / jnp.where(N0 > 0, N0, 1.0)
        mu1 = S1 / jnp.where(N1 > 0, N1, 1.0)
        c = _cat(vis, occ)
        c0 = _cat(*band(mu0, N0, p, vc.wilson))
        c1 = _cat(*band(mu1, N1, p, vc.wilson))
        split = (N0 >= 1.0) & (N1 >= 1.0)
        ok = ok & ((p.posb_quant == 0) | ~split | ((c0 == c) & (c1 == c)))
    trusted = booted & ok
    margin = jnp.where(booted & mixed, jnp.minimum(mu, 1.0 - mu), jnp.inf)
    return Decision(trusted=trusted, vis=vis, mu=mu, N=N, booted=booted, margin=margin)


# ---------------------------------------------------------------------------------------------------
# Per-frame update (§1.4)


@pytree_dataclass
class Records:
    """One frame's lane records (every stage and vertex concatenated; Q lanes)."""

    h: jax.Array  # (Q,) uint32 home hash
    chk: jax.Array  # (Q,) uint32 checksum (!= 0)
    slot: jax.Array  # (Q,) int32 the key's slot in the frame-start table (C: miss)
    obs: jax.Array  # (Q,) bool: the lane carries an observation (traced, and a writer)
    V: jax.Array  # (Q,) int32 traced visibility (0 / 1)
    u: jax.Array | None = None  # (Q, 3) int32 quantised receiver offset (gate_stats)
    beta: jax.Array | None = None  # (Q,) int32 light-split bit (gate_stats)
    trusted: jax.Array | None = None  # (Q,) bool the lane's decision (diagnostics: flips)
    decided: jax.Array | None = None  # (Q,) bool the lane was decided (a live query; diagnostics)
    margin: jax.Array | None = None  # (Q,) f32 the decision's mixed-key margin (diagnostics)


def concat(recs) -> Records:
    recs = [r for r in recs if r is not None]
    return jax.tree.map(lambda *a: jnp.concatenate(a, axis=0), *recs)


@pytree_dataclass
class UpdateStats:
    claims: jax.Array  # slots claimed this frame
    collisions: jax.Array  # observing lanes dropped: their key found no slot in its window
    halvings: jax.Array  # keys halved by the accelerated decay
    live_keys: jax.Array  # occupied slots after the update
    flips: jax.Array  # keys whose trust changed (diagnostics; 0 without)


def claim(keys, h, chk, want, J: int):
    """Claim slots for the lanes in ``want`` (their key missed): in rounds j = 0..J-1 each pending lane
    tries ``b_j``; on an empty slot the largest checksum among the candidates wins (scatter-max), winners
    keep that slot, losers go on.  Lanes of one key share (h, chk), so a key lands in at most one slot.
    Returns (keys, slot (C where unresolved))."""
    C = keys.shape[0]
    slot = jnp.full(h.shape, C, jnp.int32)
    pending = want
    for j in range(min(J, C)):
        b = probe(h, j, C)
        cand = pending & (keys[b] == 0)
        new = jnp.zeros((C,), jnp.uint32).at[jnp.where(cand, b, C)].max(chk, mode="drop")
        keys = jnp.where(keys == 0, new, keys)
        won = pending & (keys[b] == chk)
        slot = jnp.where(won, b, slot)
        pending = pending & ~won
    return keys, slot


def _seg(idx, vals, C):
    """Integer segment sum over slots (order-free: int32 scatter-add, out-of-range lanes dropped)."""
    shape = (C,) + vals.shape[1:]
    return jnp.zeros(shape, jnp.int32).at[idx].add(vals.astype(jnp.int32), mode="drop")


def update(t: Table, rec: Records, p, vc, frame) -> tuple[Table, UpdateStats]:
    """The frame's one table update from all its lane records (spec §1.4 steps 1–6)."""
    C = t.capacity
    f = jnp.asarray(frame, jnp.int32)
    hit = rec.slot < C
    # 1. claim slots for observing lanes whose key missed
    keys, claimed = claim(t.key, rec.h, rec.chk, rec.obs & ~hit, vc.bucket_slots)
    n_claims = jnp.sum((t.key == 0) & (keys != 0)).astype(jnp.int32)
    slot = jnp.where(hit, rec.slot, claimed)
    obs = rec.obs & (slot < C)
    collisions = jnp.sum(rec.obs & (slot >= C)).astype(jnp.int32)
    idx = jnp.where(obs, slot, C)
    # 2. integer segment sums
    b = jnp.minimum(slot, C - 1)
    N_old, S_old = t.N, t.S
    mu_old = jnp.where(N_old > 0, S_old / jnp.where(N_old > 0, N_old, 1.0), 0.0)
    m_lane = mu_old[b] >= 0.5
    V = rec.V.astype(jnp.int32)
    x_lane = ((V == 1) != m_lane).astype(jnp.int32)
    # one int32 scatter-add of every per-lane field (columns: 1, V, x, and with gate stats u, V u, beta,
    # beta V): one pass over the lanes instead of one per field
    cols = [jnp.ones_like(V), V, x_lane]
    if vc.gate_stats:
        cols += [rec.u[:, 0], rec.u[:, 1], rec.u[:, 2], rec.u[:, 0] * V, rec.u[:, 1] * V, rec.u[:, 2] * V,
                 rec.beta, rec.beta * V]
    sums = _seg(idx, jnp.stack(cols, axis=1), C)
    n_b, s_b = sums[:, 0], sums[:, 1]
    x_b = jnp.where(N_old > 0, sums[:, 2], ((s_b > 0) & (s_b < n_b)).astype(jnp.int32))
    # 3. decay, 4. accelerated decay on disagreement
    d = jnp.exp2(-1.0 / p.decay_period.astype(jnp.float32))
    nb_f = n_b.astype(jnp.float32)
    frac = s_b.astype(jnp.float32) / jnp.maximum(nb_f, 1.0)
    halve = ((p.accel_decay_disagree > 0) & (N_old > 0) & (N_old >= p.ct) & (n_b > 0)
             & (jnp.abs(frac - mu_old) > p.accel_decay_disagree))
    k = jnp.where(halve, d * 0.5, d)
    # (d * 0.5 is exact: halving a float is exact, so F * d / 2 == (F * d) / 2 bitwise.)

    def dec(F):
        kk = k if F.ndim == 1 else k[:, None]
        return F * kk

    # 5. accumulate
    S = dec(S_old) + s_b.astype(jnp.float32)
    N = dec(N_old) + nb_f
    t_dis = jnp.where(x_b > 0, f, t.t_dis)
    out = t.replace(key=keys, S=S, N=N, t_dis=t_dis)
    if vc.gate_stats:
        u_b, y_b, n1_b, s1_b = sums[:, 3:6], sums[:, 6:9], sums[:, 9], sums[:, 10]
        out = out.replace(U=dec(t.U) + u_b.astype(jnp.float32), Y=dec(t.Y) + y_b.astype(jnp.float32),
                          N1=dec(t.N1) + n1_b.astype(jnp.float32), S1=dec(t.S1) + s1_b.astype(jnp.float32))
    flips = jnp.int32(0)
    if vc.diagnostics and out.trusted_prev is not None and rec.trusted is not None:
        dec_idx = jnp.where(rec.decided & hit, rec.slot, C)
        t_now = jnp.zeros((C,), jnp.int8).at[dec_idx].max(rec.trusted.astype(jnp.int8), mode="drop")
        seen = jnp.zeros((C,), bool).at[dec_idx].set(True, mode="drop")
        flips = jnp.sum(seen & (t_now != t.trusted_prev)).astype(jnp.int32)
        out = out.replace(trusted_prev=jnp.where(seen, t_now, t.trusted_prev),
                          margin=jnp.minimum(t.margin, jnp.min(jnp.where(rec.decided, rec.margin, jnp.inf),
                                                               initial=jnp.inf)))
    # 6. evict
    ev = (out.key != 0) & (out.N < p.n_evict) & (n_b == 0)
    out = evict(out, ev)
    live = jnp.sum(out.key != 0).astype(jnp.int32)
    return out, UpdateStats(claims=n_claims, collisions=collisions, halvings=jnp.sum(halve).astype(jnp.int32),
                            live_keys=live, flips=flips)


def evict(t: Table, ev) -> Table:
    """Empty the slots in ``ev`` (key 0, sums 0, t_dis never)."""
    z = lambda a: jnp.where(ev if a.ndim == 1 else ev[:, None], jnp.zeros((), a.dtype), a)  # noqa: E731
    out = t.replace(key=jnp.where(ev, jnp.uint32(0), t.key), S=z(t.S), N=z(t.N),
                    t_dis=jnp.where(ev, jnp.int32(NEVER), t.t_dis))
    if t.U is not None:
        out = out.replace(U=z(t.U), Y=z(t.Y), S1=z(t.S1), N1=z(t.N1))
    if t.trusted_prev is not None:
        out = out.replace(trusted_prev=z(t.trusted_prev))
    return out


__all__ = ["Table", "Decision", "Records", "UpdateStats", "NEVER", "empty", "lookup", "decide", "claim", "update",
           "evict", "concat", "band", "wilson_bounds", "nbytes", "probe"]
