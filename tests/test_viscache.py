"""Visibility cache, core and synthetic (spec ``../shared/docs/viscache.md`` §5): the table functions
(``restirjax/viscache/table.py``) driven directly with identity addressing (home hash h = the slot,
checksum chk = slot + 1), and the configuration's validation.

Properties here (§5 numbering): 3 (exact part: the skipped set is monotone in vt), 4 (``update`` is
order-free), 5 (validation), 6 (runaway oscillation on 4,096 synthetic keys), 7 (core: gate neutrality
of history-unanimous keys), 8 (unanimity exactness), 9 (Wilson golden values), 11 (claim).  The render
parts are in test_viscache_render.py.

Random tables are drawn from a seed; with ``hypothesis`` installed the seeds are hypothesis' (a
failure prints the seed), otherwise a fixed list of seeds.  No test here is statistical.
"""
from __future__ import annotations

import functools
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import knobs as K
from restirjax.viscache import table as T
from restirjax.viscache.config import VisCacheStatic, make_params

try:  # property tests over random tables: hypothesis if installed, else a seeded loop
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as hst
except ImportError:  # pragma: no cover
    given = None

ROOT = Path(__file__).resolve().parents[1]
NEVER = T.NEVER


def random_seeds(n: int):
    """Run the test over ``n`` random seeds: hypothesis' integers, or seeds 0..n-1 without hypothesis."""
    def deco(fn):
        if given is not None:
            return settings(max_examples=n, deadline=None, derandomize=True,
                            suppress_health_check=list(HealthCheck))(given(seed=hst.integers(0, 2**32 - 1))(fn))
        return pytest.mark.parametrize("seed", list(range(n)))(fn)
    return deco


def vc_static(**kw) -> VisCacheStatic:
    kw.setdefault("mode", "skip")
    return VisCacheStatic(**kw)


@functools.partial(jax.jit, static_argnums=(4,))
def _decide(t, slot, hit, p, vc, frame):
    return T.decide(t, slot, hit, p, vc, frame)


_lookup = jax.jit(T.lookup, static_argnums=(3,))
_claim = jax.jit(T.claim, static_argnums=(4,))


@functools.partial(jax.jit, static_argnums=(3,))
def _update(t, rec, p, vc, frame):
    return T.update(t, rec, p, vc, frame)


def table_arrays(t: T.Table) -> dict:
    return {k: np.asarray(getattr(t, k)) for k in ("key", "S", "N", "t_dis", "margin", "U", "Y", "S1", "N1",
                                                   "trusted_prev") if getattr(t, k) is not None}


def assert_tables_identical(a: T.Table, b: T.Table):
    A, B = table_arrays(a), table_arrays(b)
    assert A.keys() == B.keys()
    for k in A:
        assert A[k].dtype == B[k].dtype and np.array_equal(A[k], B[k], equal_nan=True), k
        assert np.array_equal(np.atleast_1d(A[k]).view(np.uint8), np.atleast_1d(B[k]).view(np.uint8)), k  # bitwise (signed zeros, NaN payloads)


def random_table(rng, C: int, gate_stats: bool = True) -> T.Table:
    """A table with every kind of slot: empty, booted / unbooted, history-unanimous (S = v N, Y = v U,
    S1 = v N1 bitwise) and mixed keys (t_dis set), with consistent sums (0 <= S1 <= S, N1 <= N, ...)."""
    kind = rng.integers(0, 5, C)  # 0 empty, 1 unanimous visible, 2 unanimous occluded, 3/4 mixed
    N = rng.choice([0.5, 1.0, 1.99, 2.0, 3.0, 7.5, 40.0, 300.0], C).astype(np.float32) * rng.uniform(0.5, 1.5, C).astype(np.float32)
    mu = np.where(kind == 1, 1.0, np.where(kind == 2, 0.0, rng.choice([0.0, 0.02, 0.1, 0.3, 0.5, 0.7, 0.9, 0.98, 1.0], C)
                                                        * rng.uniform(0.9, 1.0, C)))
    f1 = rng.uniform(0, 1, C)  # fraction of N with light-split bit 1
    N1 = (N * f1).astype(np.float32)
    U = rng.uniform(-128, 127, (C, 3)).astype(np.float32) * N[:, None]
    uni = (kind == 1) | (kind == 2)
    v = (kind == 1).astype(np.float32)
    S = np.where(uni, v * N, np.float32(mu) * N).astype(np.float32)
    # mixed keys: split S over the two halves with random visibility fractions (within bounds)
    mu1 = np.clip(mu + rng.uniform(-0.5, 0.5, C), 0, 1)
    S1 = np.where(uni, v * N1, np.minimum(np.minimum(mu1 * N1, S), N1)).astype(np.float32)
    S1 = np.where(uni, S1, np.maximum(S1, S - (N - N1))).astype(np.float32)
    Y = np.where(uni[:, None], v[:, None] * U, rng.uniform(-1, 1, (C, 3)).astype(np.float32) * np.abs(U)).astype(np.float32)
    t_dis = np.where(uni, NEVER, rng.integers(-5, 40, C)).astype(np.int32)
    empty = kind == 0
    key = np.where(empty, 0, np.arange(C) + 1).astype(np.uint32)
    z = lambda a: np.where(empty if a.ndim == 1 else empty[:, None], 0, a).astype(a.dtype)  # noqa: E731
    t = T.empty(C, gate_stats, False).replace(key=jnp.asarray(key), S=jnp.asarray(z(S)), N=jnp.asarray(z(N)),
                                               t_dis=jnp.asarray(np.where(empty, NEVER, t_dis).astype(np.int32)))
    if gate_stats:
        t = t.replace(U=jnp.asarray(z(U)), Y=jnp.asarray(z(Y)), S1=jnp.asarray(z(S1)), N1=jnp.asarray(z(N1)))
    return t


def identity_lanes(rng, t: T.Table, Q: int):
    """Q lanes on random keys of ``t`` (identity addressing), some of them missing keys."""
    C = t.capacity
    h = rng.integers(0, C, Q).astype(np.uint32)
    slot, hit = T.lookup(t.key, jnp.asarray(h), jnp.asarray(h + 1), 1)
    return slot, hit


# ---------------------------------------------------------------------------------------------------
# 3. The skipped set is monotone in vt (exact, for any fixed table and lanes)


def _skipped(t, slot, hit, vc, frame, xi, **knobs):
    d = _decide(t, slot, hit, make_params(**knobs), vc, jnp.int32(frame))
    trusted = np.asarray(d.trusted)
    return trusted & ~(xi < knobs.get("probe_rate", 0.0))  # skip: a trusted query is traced iff xi < probe_rate


@random_seeds(60)
def test_skipped_set_monotone_in_vt(seed):
    """vt1 <= vt2 => skipped(vt1) is a subset of skipped(vt2), same table, lanes, probe draws and other knobs.
    Any gate values with posb_quant = 0 and vt in [0, 1]; with the light-split gate (posb_quant >= 1), vt in
    [0, 1/2] (above 1/2 see the xfail below)."""
    rng = np.random.default_rng(seed)
    t = random_table(rng, 64)
    slot, hit = identity_lanes(rng, t, 256)
    xi = rng.uniform(0, 1, 256)
    vc = vc_static()
    knobs = dict(ct=float(rng.choice([0.0, 1.0, 2.0, 5.0])), se=float(rng.choice([math.inf, 0.05, 0.2])),
                 fd=int(rng.choice([0, 4, 30])), cwf=float(rng.choice([1.0, 0.25, 0.05])),
                 probe_rate=float(rng.choice([0.0, 0.3])))
    frame = int(rng.integers(0, 50))
    for posb, top in ((0, 1.0), (int(rng.integers(1, 5)), 0.5)):
        vts = np.sort(np.concatenate([rng.uniform(0, top, 6), [0.0, top]]))
        prev = None
        for vt in vts:
            sk = _skipped(t, slot, hit, vc, frame, xi, vt=float(vt), posb_quant=posb, **knobs)
            if prev is not None:
                assert np.all(sk >= prev), (posb, vt)  # nothing skipped at a smaller vt is traced at a larger one
            prev = sk


@pytest.mark.xfail(strict=True, reason="spec §5.3 says 'any fixed table'; with posb_quant >= 1 and vt > 1/2 the "
                   "light-split gate compares band *categories* (vis / occ), and a half's mu moves from occ to vis "
                   "while the key's mu stays occ, so a key trusted at vt = 0.3 is refused at vt = 0.85 (the spec's "
                   "own band and posb definitions; monotone for vt <= 1/2, tested above)")
def test_skipped_set_monotone_in_vt_above_half_with_light_split():
    # one key: N = 10, S = 1 (mu = 0.1); halves N0 = N1 = 5, S1 = 0 (mu1 = 0), S0 = 1 (mu0 = 0.2)
    t = T.empty(1, True, False)
    t = t.replace(key=jnp.array([1], jnp.uint32), S=jnp.array([1.0]), N=jnp.array([10.0]), S1=jnp.array([0.0]),
                  N1=jnp.array([5.0]), t_dis=jnp.array([3], jnp.int32))
    slot, hit = jnp.array([0], jnp.int32), jnp.array([True])
    vc = vc_static()
    lo = _skipped(t, slot, hit, vc, 10, np.ones(1), vt=0.3, posb_quant=1)
    hi = _skipped(t, slot, hit, vc, 10, np.ones(1), vt=0.85, posb_quant=1)
    assert lo[0]  # all three of mu, mu0, mu1 are occ at vt = 0.3
    assert np.all(hi >= lo)


# ---------------------------------------------------------------------------------------------------
# 4. Determinism: update is order-free


@random_seeds(20)
def test_update_is_order_free(seed):
    """The same lane records in a random permutation give the same table bit for bit (every field, with gate
    stats and diagnostics) and the same update counters: the per-slot sums are int32 scatter-adds and the
    claim a scatter-max."""
    rng = np.random.default_rng(seed)
    C = int(rng.choice([16, 64]))
    t = random_table(rng, C)
    t = t.replace(trusted_prev=jnp.asarray(rng.integers(0, 2, C).astype(np.int8)), margin=jnp.float32(0.3))
    Q = 400
    # lanes over the table's keys and over new keys (random homes: contested claims, collisions)
    h = rng.integers(0, C, Q).astype(np.uint32)
    chk = np.where(rng.uniform(size=Q) < 0.5, h + 1, rng.integers(C + 1, C + 40, Q)).astype(np.uint32)
    J = int(rng.choice([1, 3]))
    vc = vc_static(gate_stats=True, diagnostics=True, bucket_slots=J)
    slot, _ = T.lookup(t.key, jnp.asarray(h), jnp.asarray(chk), J)
    rec = T.Records(h=jnp.asarray(h), chk=jnp.asarray(chk), slot=slot, obs=jnp.asarray(rng.uniform(size=Q) < 0.8),
                    V=jnp.asarray(rng.integers(0, 2, Q).astype(np.int32)),
                    u=jnp.asarray(rng.integers(-128, 128, (Q, 3)).astype(np.int32)),
                    beta=jnp.asarray(rng.integers(0, 2, Q).astype(np.int32)),
                    trusted=jnp.asarray(rng.uniform(size=Q) < 0.5), decided=jnp.asarray(rng.uniform(size=Q) < 0.9),
                    margin=jnp.asarray(rng.uniform(0, 0.5, Q).astype(np.float32)))
    p = make_params(ct=2.0, accel_decay_disagree=float(rng.choice([0.0, 0.05, 0.3])),
                    decay_period=int(rng.choice([1, 7, 64])), n_evict=float(rng.choice([0.0, 0.125, 1.0])))
    perm = jnp.asarray(rng.permutation(Q))
    a, sa = _update(t, rec, p, vc, jnp.int32(17))
    b, sb = _update(t, jax.tree.map(lambda x: x[perm], rec), p, vc, jnp.int32(17))
    assert_tables_identical(a, b)
    for k in ("claims", "collisions", "halvings", "live_keys", "flips"):
        assert int(getattr(sa, k)) == int(getattr(sb, k)), k


# ---------------------------------------------------------------------------------------------------
# 5. Validation: bad viscache configs fail in configure, naming the key


BAD = [
    ({"viscache.vt": 1.5}, "viscache.vt"),
    ({"viscache.vt": -0.1}, "viscache.vt"),
    ({"viscache.ct": -1.0}, "viscache.ct"),
    ({"viscache.capacity": 3}, "viscache.capacity"),  # not a power of two
    ({"viscache.capacity": 1 << 27}, "viscache.capacity"),
    ({"viscache.bucket_slots": 0}, "viscache.bucket_slots"),
    ({"viscache.bucket_slots": 33}, "viscache.bucket_slots"),
    ({"viscache.decay_period": 0}, "viscache.decay_period"),
    ({"viscache.accel_decay_disagree": 1.5}, "viscache.accel_decay_disagree"),
    ({"viscache.footprint_px": 0.0}, "viscache.footprint_px"),
    ({"viscache.env_bins": 0}, "viscache.env_bins"),
    ({"viscache.posb_quant": 5}, "viscache.posb_quant"),
    ({"viscache.mode": "cv_rr", "viscache.q_min": 0.0}, "viscache.q_min"),
    ({"viscache.probe_rate": 1.5}, "viscache.probe_rate"),
    ({"viscache.mode": "sometimes"}, "viscache.mode"),
    ({"viscache.stages": "nee+shadow"}, "viscache.stages"),
    ({"viscache.mode": "cv_rr", "viscache.stages": "candidate"}, "viscache.stages"),
    ({"viscache.mode": "cv_rr", "viscache.stages": "final+bias"}, "viscache.stages"),
    ({"viscache.gate_stats": False, "viscache.cwf": 0.5}, "viscache.cwf"),
    ({"viscache.gate_stats": False, "viscache.posb_quant": 1}, "viscache.posb_quant"),
    ({"viscache.wilson": True, "viscache.vt": 0.1}, "viscache.vt"),
    ({"viscache.wilson": True, "viscache.se": 0.1}, "viscache.se"),
    ({"viscache.mode": "cv_rr", "viscache.probe_rate": 0.5}, "viscache.probe_rate"),  # a skip-only knob
]


@pytest.mark.parametrize("integrator", ["vanilla", "restir_3d"])
@pytest.mark.parametrize("knobs,key", BAD, ids=[k for _, k in BAD])
def test_bad_config_raises_naming_the_key(no_render, integrator, knobs, key):
    with pytest.raises(K.KnobError) as e:
        K.configure(integrator, knobs, 16, 16, seed=3, features=("viscache",))
    assert e.value.key == key and str(e.value).startswith(f"{key}=")


def test_good_extremes_are_accepted(no_render):
    c = K.configure("vanilla", {"viscache.ct": math.inf, "viscache.vt": 0.0, "viscache.capacity": 1,
                                "viscache.decay_period": 1, "viscache.bucket_slots": 32}, 16, 16, features=("viscache",))
    assert c.cfg.viscache.capacity == 1 and math.isinf(float(c.params.viscache.ct))
    c = K.configure("restir_3d", {"viscache.mode": "cv_rr", "viscache.stages": "final", "viscache.q_min": 1.0}, 16, 16,
                    features=("viscache",))
    assert c.cfg.viscache.stages == ("final",)


def test_ladder_step12_bad_viscache_exits_2_before_rendering(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["RESTIRJAX_RESULTS"] = str(tmp_path / "results")
    p = subprocess.run([sys.executable, "-m", "ladder", "step=12", "viscache.vt=2", f"results_dir={tmp_path / 'results'}",
                        f"jax_cache_dir={tmp_path / 'jax'}"], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 2, (p.stdout[-2000:], p.stderr[-2000:])
    assert "viscache.vt=2 is not allowed" in p.stderr and "Traceback" not in p.stderr
    # nothing rendered: no metrics, no image, no reference
    out = tmp_path / "results"
    assert not out.exists() or not [f for f in out.rglob("*") if f.suffix in (".parquet", ".exr", ".npz")]


# ---------------------------------------------------------------------------------------------------
# 6. Runaway oscillation (synthetic keys, spec §1.5)

N_KEYS = 4096
RUNAWAY = vc_static(capacity=N_KEYS, bucket_slots=1, gate_stats=False, diagnostics=False)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _simulate(n_t: int, frames: int, seed, ad):
    """4,096 independent keys (identity addressing), true visibility p ~ U(0.2, 0.8) fixed; every frame each
    key is decided against the frame-start table, an untrusted key gets n_t observations ~ Bernoulli(p), a
    trusted one is skipped (probe_rate 0, skip_value mean).  ct = 2, vt = 0.1, P = 64.  The observation
    stream depends only on the seed (paired across ad).  Returns per frame: trusted (frames, keys),
    the skip's bias [trusted](mu - p), N at the frame's start; and the last table."""
    p = make_params(ct=2.0, vt=0.1, decay_period=64, accel_decay_disagree=ad)
    key = jax.random.key(seed)
    ptrue = jax.random.uniform(jax.random.fold_in(key, 0), (N_KEYS,), minval=0.2, maxval=0.8)
    h = jnp.repeat(jnp.arange(N_KEYS, dtype=jnp.uint32), n_t)
    chk = h + jnp.uint32(1)

    def step(t, f):
        slot, hit = T.lookup(t.key, h, chk, 1)
        d = T.decide(t, slot, hit, p, RUNAWAY, f)
        V = jax.random.bernoulli(jax.random.fold_in(jax.random.fold_in(key, 1), f), jnp.repeat(ptrue, n_t))
        t2, _ = T.update(t, T.Records(h=h, chk=chk, slot=slot, obs=~d.trusted, V=V.astype(jnp.int32)), p, RUNAWAY, f)
        tr = d.trusted[::n_t]
        return t2, (tr, jnp.where(tr, d.mu[::n_t] - ptrue, 0.0), t.N, t.S)

    t_end, out = jax.lax.scan(step, T.empty(N_KEYS, False, False), jnp.arange(frames, dtype=jnp.int32))
    return out, t_end, ptrue


def _runaway(n_t, seed, ad, frames=512):
    (tr, bias, N, S), t_end, ptrue = _simulate(n_t, frames, seed, jnp.float32(ad))
    tr, bias = np.asarray(tr), np.asarray(bias)
    return dict(skip=tr.mean(), bias=np.abs(bias.mean(axis=0)).mean(), trusted=tr, N=np.asarray(N), S=np.asarray(S),
                t_end=t_end, ptrue=np.asarray(ptrue))


def _numpy_runaway(n_t, seed, ad, frames):
    """The same simulation written directly from spec §1.4 / §1.6 in numpy (an independent check of
    ``decide``/``update``): per key f32 sums S, N; trust; decay; halving; eviction."""
    key = jax.random.key(seed)
    ptrue = np.asarray(jax.random.uniform(jax.random.fold_in(key, 0), (N_KEYS,), minval=0.2, maxval=0.8))
    S = np.zeros(N_KEYS, np.float32)
    N = np.zeros(N_KEYS, np.float32)
    d = np.float32(np.asarray(jnp.exp2(-1.0 / jnp.float32(64))))  # the device's d, so both use one constant
    ct, vt = np.float32(2.0), np.float32(0.1)
    skips = []
    for f in range(frames):
        mu = np.where(N > 0, S / np.where(N > 0, N, 1), 0).astype(np.float32)
        tr = (N > 0) & (N >= ct) & ((mu >= np.float32(1) - vt) | (mu <= vt))
        V = np.asarray(jax.random.bernoulli(jax.random.fold_in(jax.random.fold_in(key, 1), f),
                                            np.repeat(ptrue, n_t))).reshape(N_KEYS, n_t)
        nb = np.where(tr, 0, n_t)
        sb = np.where(tr, 0, V.sum(1))
        halve = (ad > 0) & (N > 0) & (N >= ct) & (nb > 0) & (np.abs(sb / np.maximum(nb, 1) - mu) > np.float32(ad))
        k = np.where(halve, d * np.float32(0.5), d).astype(np.float32)
        S, N = S * k + sb.astype(np.float32), N * k + nb.astype(np.float32)
        ev = (N < np.float32(0.125)) & (nb == 0)
        S[ev], N[ev] = 0, 0
        skips.append(tr)
    return np.asarray(skips)


@pytest.mark.parametrize("seed", [3, 7])
def test_runaway_oscillation_synthetic(seed):
    """Spec §5.6 on 4,096 keys, 512 frames, n_t = 1: (a) ad = 0.05 and 0.1 give bit-identical trajectories;
    (b) skips at every ad > 0 >= 5x those at ad = 0 and mean per-key |bias| >= 4x; (c) the three ad > 0 skip
    fractions within 0.05; (d) n_t = 16: skip(ad = 0.3) <= 2 skip(0) + 0.01.  Plus the fixed point N* ~ 2 n_t
    of the halved keys, and an independent numpy re-implementation of the rules agrees."""
    r = {ad: _runaway(1, seed, ad) for ad in (0.0, 0.05, 0.1, 0.3)}
    # (a) bit-identical trajectories: trust and the frame-start N, S of every key in every frame, the last table
    a, b = r[0.05], r[0.1]
    assert np.array_equal(a["trusted"], b["trusted"])
    assert np.array_equal(a["N"].view(np.uint32), b["N"].view(np.uint32))
    assert np.array_equal(a["S"].view(np.uint32), b["S"].view(np.uint32))
    assert_tables_identical(a["t_end"], b["t_end"])
    # (b), (c)
    for ad in (0.05, 0.1, 0.3):
        assert r[ad]["skip"] >= 5 * r[0.0]["skip"], (ad, r[ad]["skip"], r[0.0]["skip"])
        assert r[ad]["bias"] >= 4 * r[0.0]["bias"], (ad, r[ad]["bias"], r[0.0]["bias"])
    sk = [r[ad]["skip"] for ad in (0.05, 0.1, 0.3)]
    assert max(sk) - min(sk) <= 0.05, sk
    # the mechanism: with ad > 0 the keys sit near N* = 2 n_t (mean N ~ 2.4 measured); ad = 0 near n P / ln 2
    assert np.asarray(r[0.1]["t_end"].N).mean() < 4.0 < 50.0 < np.asarray(r[0.0]["t_end"].N).mean()
    # (d) many observations per key-frame: the attractor weakens
    s0, s3 = _runaway(16, seed, 0.0)["skip"], _runaway(16, seed, 0.3)["skip"]
    assert s3 <= 2 * s0 + 0.01, (s3, s0)
    # the table's trajectory is the rules' trajectory (numpy, 128 frames for time).  Tolerance: 1e-3 of the
    # key-frames, in case a backend contracts a multiply-add (one ulp moves a key across ct once in a while);
    # on CPU they agree exactly.
    for ad in (0.0, 0.3):
        ref = _numpy_runaway(1, seed, ad, 128)
        assert np.mean(ref != r[ad]["trusted"][:128]) <= 1e-3, ad


# ---------------------------------------------------------------------------------------------------
# 7 (core). Gate neutrality: history-unanimous keys decide alike over a grid of gate values


def _unanimous_table(rng, C: int, frames: int, ad: float = 0.0):
    """A table built by ``update`` from constant-visibility observations (keys 0..C/2-1 visible on even
    slots, occluded on odd ones) and mixed keys in the upper half, with random counts, receiver offsets and
    light-split bits per frame and a random decay period per frame.  Returns (table, v per slot (NaN:
    mixed), the number of halvings)."""
    vc = vc_static(capacity=C, bucket_slots=1, gate_stats=True, diagnostics=False)
    t = T.empty(C, True, False)
    v = np.where(np.arange(C) < C // 2, (np.arange(C) % 2 == 0).astype(float), np.nan)
    halvings = 0
    for f in range(frames):
        n = rng.integers(0, 5, C)  # observations per key this frame (0: decay only)
        lanes = np.repeat(np.arange(C), n)
        Q = 4 * C  # lanes padded to a fixed count (one compilation): padding lanes carry no observation
        obs = np.arange(Q) < len(lanes)
        lanes = np.concatenate([lanes, np.zeros(Q - len(lanes), int)])
        h = lanes.astype(np.uint32)
        slot, _ = _lookup(t.key, jnp.asarray(h), jnp.asarray(h + 1), 1)
        V = np.where(np.isnan(v[lanes]), rng.integers(0, 2, Q), np.nan_to_num(v[lanes])).astype(np.int32)
        rec = T.Records(h=jnp.asarray(h), chk=jnp.asarray(h + 1), slot=slot, obs=jnp.asarray(obs), V=jnp.asarray(V),
                        u=jnp.asarray(rng.integers(-128, 128, (Q, 3)).astype(np.int32)),
                        beta=jnp.asarray(rng.integers(0, 2, Q).astype(np.int32)))
        p = make_params(ct=1.0, decay_period=int(rng.choice([1, 2, 3, 7, 64, 1000, 1 << 20])), accel_decay_disagree=ad,
                        n_evict=0.0)
        t, us = _update(t, rec, p, vc, jnp.int32(f))
        halvings += int(us.halvings)
    return t, v, halvings


def test_gate_neutrality_of_unanimous_keys():
    """Gate-neutrality lemma (§1.6): for a history-unanimous key, trust = hit & N > 0 & N >= ct for every
    vt in [0, 1], se >= 0, fd >= 0, cwf >= 0, q >= 0, and its verdict is its value (vt < 1: at vt = 1 the
    band calls every key visible, by definition)."""
    rng = np.random.default_rng(11)
    C = 64
    t, v, _ = _unanimous_table(rng, C, 12)
    uni = ~np.isnan(v)
    slots = np.arange(C)
    assert np.all(np.asarray(t.t_dis)[uni] == NEVER) and np.all(np.asarray(t.key)[uni] != 0)
    slot, hit = T.lookup(t.key, jnp.asarray(slots.astype(np.uint32)), jnp.asarray((slots + 1).astype(np.uint32)), 1)
    Nk = np.asarray(t.N)
    vc = vc_static(gate_stats=True)
    grid = [dict(ct=ct, vt=vt, se=se, fd=fd, cwf=cwf, posb_quant=q)
            for ct in (0.0, 2.0, float(np.median(Nk[uni])))
            for vt in (0.0, 0.01, 0.1, 0.3, 0.5, 0.99, 1.0) for se in (0.0, 0.05, math.inf) for fd in (0, 1, 8, 1000)
            for cwf in (0.0, 0.25, 1.0) for q in (0, 1, 2, 4)]
    ps = make_params(**{k: np.array([g[k] for g in grid]) for k in grid[0]})  # one batch of parameter sets
    ps = jax.tree.map(lambda a: jnp.broadcast_to(a, (len(grid),)), ps)
    d = jax.jit(jax.vmap(lambda p: T.decide(t, slot, hit, p, vc, jnp.int32(20))))(ps)
    trusted, vis = np.asarray(d.trusted), np.asarray(d.vis)
    n_split = 0
    for i, g in enumerate(grid):
        booted = uni & (Nk > 0) & (Nk >= g["ct"])
        n_split += 0 < booted.sum() < uni.sum()
        assert np.array_equal(trusted[i][uni], booted[uni]), g
        if g["vt"] < 1.0:
            assert np.array_equal(vis[i][booted], v[booted] == 1.0), g
    assert n_split > 0  # some ct leaves unanimous keys on both sides of the boot threshold


# ---------------------------------------------------------------------------------------------------
# 8. Unanimity exactness


@random_seeds(30)
def test_unanimity_exactness(seed):
    """Random sequences of decay (random P per frame, P = 1 halves), accelerated halving (mixed keys in the
    same updates, ad > 0) and integer accumulation: every constant-V key has, bitwise, S = V N, Y = mu U,
    S1 = mu N1, S - S1 = mu (N - N1), mu = S / N = V and t_dis = never.  (A constant-V key never disagrees
    with its mu, so it is never the halved one; the halved keys share its vectorised update.)"""
    rng = np.random.default_rng(seed)
    C = 32
    t, v, halvings = _unanimous_table(rng, C, int(rng.integers(1, 25)), ad=float(rng.choice([0.0, 0.05, 0.3])))
    uni = ~np.isnan(v) & (np.asarray(t.key) != 0)
    S, N, S1, N1 = (np.asarray(getattr(t, k)) for k in ("S", "N", "S1", "N1"))
    U, Y = np.asarray(t.U), np.asarray(t.Y)
    vv = v[uni].astype(np.float32)
    # exact f32 equality (no tolerance; == also equates the +0 of Y with the -0 of 0 * negative U)
    assert np.array_equal(S[uni], vv * N[uni])
    assert np.array_equal(Y[uni], vv[:, None] * U[uni])
    assert np.array_equal(S1[uni], vv * N1[uni])
    assert np.array_equal(S[uni] - S1[uni], vv * (N[uni] - N1[uni]))
    assert np.all(np.asarray(t.t_dis)[uni] == NEVER)
    d = _decide(t, jnp.arange(C, dtype=jnp.int32), jnp.asarray(np.asarray(t.key) != 0), make_params(), vc_static(),
                jnp.int32(99))
    assert np.array_equal(np.asarray(d.mu)[uni], vv)


def test_unanimity_exactness_sees_halvings():
    """The sequences above do run the halving branch (on their mixed keys)."""
    _, _, halvings = _unanimous_table(np.random.default_rng(5), 32, 20, ad=0.05)
    assert halvings > 0


# ---------------------------------------------------------------------------------------------------
# 9. Wilson golden values


def test_wilson_golden_values():
    """Wilson score interval: 10 of 11 at z = 1.96 -> (0.62264, 0.98377); 100 of 100 -> lower bound 0.96300.
    Tolerance 6e-6: the golden values are rounded to 5 decimals (5e-6) plus f32 rounding (~1e-7)."""
    lo, hi = T.wilson_bounds(jnp.float32(10 / 11), jnp.float32(11), jnp.float32(1.96))
    assert abs(float(lo) - 0.62264) < 6e-6 and abs(float(hi) - 0.98377) < 6e-6
    lo, hi = T.wilson_bounds(jnp.float32(1.0), jnp.float32(100), jnp.float32(1.96))
    assert abs(float(lo) - 0.96300) < 6e-6 and float(hi) == pytest.approx(1.0, abs=1e-6)
    lo, hi = T.wilson_bounds(jnp.float32(0.0), jnp.float32(100), jnp.float32(1.96))  # the mirror image
    assert float(lo) == pytest.approx(0.0, abs=1e-6) and abs(float(hi) - 0.03700) < 6e-6


@pytest.mark.parametrize("z,eps", [(1.645, 0.01), (1.96, 0.01), (1.645, 0.05), (2.576, 0.005)])
def test_wilson_unanimous_trust_switches_on_above_threshold(z, eps):
    """A unanimous key (mu = 1 or 0) is trusted in Wilson mode iff N > z^2 (1 - eps) / eps (268 at z = 1.645,
    eps = 0.01; 381 at z = 1.96): checked at the integers on both sides of the threshold and far from it."""
    thr = z * z * (1 - eps) / eps
    ns = np.array([math.floor(thr) - 5, math.floor(thr), math.floor(thr) + 1, math.floor(thr) + 20], np.float32)
    # the integers straddle it, with lower bounds >= 1e-6 from 1 - eps: well resolved by f32 (~1e-7 rounding)
    lb = lambda n: n / (n + z * z)  # noqa: E731  (the Wilson lower bound of mu = 1)
    assert lb(math.floor(thr)) < 1 - eps - 1e-6 and lb(math.floor(thr) + 1) > 1 - eps + 1e-6
    C = 2 * len(ns)
    N = np.concatenate([ns, ns]).astype(np.float32)
    S = np.concatenate([ns, np.zeros_like(ns)]).astype(np.float32)  # visible keys, then occluded keys
    t = T.empty(C, False, False).replace(key=jnp.arange(1, C + 1, dtype=jnp.uint32), S=jnp.asarray(S), N=jnp.asarray(N))
    d = _decide(t, jnp.arange(C, dtype=jnp.int32), jnp.ones(C, bool),
                make_params(ct=1.0, wilson_z=z, wilson_eps=eps), vc_static(wilson=True, gate_stats=False), jnp.int32(0))
    want = np.concatenate([ns > thr, ns > thr])
    assert np.array_equal(np.asarray(d.trusted), want), (np.asarray(d.trusted), want)
    assert np.array_equal(np.asarray(d.vis)[want], (S > 0)[want])


# ---------------------------------------------------------------------------------------------------
# 11. Claim: one slot per key, the largest checksum wins a contested slot


def _claim_reference(keys, h, chk, want, J):
    """Spec §1.4 step 1 in numpy: rounds j < J; pending keys try b_j; each empty tried slot goes to the
    largest checksum trying it; winners stop."""
    keys = keys.copy()
    C = len(keys)
    pend = {int(c): int(hh) for hh, c, w in zip(h, chk, want) if w}
    got = {}
    for j in range(min(J, C)):
        tries = {}
        for c, hh in pend.items():
            b = (hh + j) & (C - 1)
            if keys[b] == 0:
                tries.setdefault(b, []).append(c)
        for b, cs in tries.items():
            keys[b] = max(cs)
        for c, hh in list(pend.items()):
            b = (hh + j) & (C - 1)
            if keys[b] == c:
                got[c] = b
                del pend[c]
    return keys, got


@random_seeds(40)
def test_claim_unique_and_largest_checksum_wins(seed):
    """After ``claim`` and after ``update``: no checksum holds two slots (so none two of its probe window),
    every observing key whose window had room got a slot the following lookups find, the table equals the
    rule's (largest checksum wins each contested empty slot) exactly, and vc_collisions counts the observing
    lanes of the keys left without a slot."""
    rng = np.random.default_rng(seed)
    C = int(rng.choice([4, 32]))
    J = int(rng.choice([1, 2, 5]))
    n_keys = int(rng.integers(1, 3 * C))
    chks = rng.choice(np.arange(1, 10 * C + 1), n_keys, replace=False).astype(np.uint32)  # distinct keys
    homes = rng.integers(0, max(1, C // int(rng.choice([1, 4]))), n_keys).astype(np.uint32)  # crowded homes
    pre = rng.uniform(size=n_keys) < 0.3  # some keys are already in the table (placed by an earlier update)
    placed = np.zeros(C, np.uint32)
    for c, hh, pr in zip(chks, homes, pre):
        if pr:
            for j in range(min(J, C)):
                b = (int(hh) + j) & (C - 1)
                if placed[b] == 0:
                    placed[b] = c
                    break
    t0 = T.empty(C, False, False).replace(key=jnp.asarray(placed), N=jnp.asarray((placed != 0).astype(np.float32) * 5.0),
                                          S=jnp.asarray((placed != 0).astype(np.float32) * 5.0))
    Q = 6 * 32  # lanes (a fixed count: one compilation per (C, J))
    lane_key = rng.integers(0, n_keys, Q)
    h, chk = homes[lane_key], chks[lane_key]
    obs = (rng.uniform(size=Q) < 0.9) & (np.arange(Q) < rng.integers(1, Q + 1))
    slot, hit = _lookup(t0.key, jnp.asarray(h), jnp.asarray(chk), J)
    want = obs & ~np.asarray(hit)
    keys, got = _claim(t0.key, jnp.asarray(h), jnp.asarray(chk), jnp.asarray(want), J)
    keys = np.asarray(keys)
    ref_keys, ref_got = _claim_reference(placed, h, chk, want, J)
    assert np.array_equal(keys, ref_keys)
    got = np.asarray(got)
    assert got.tolist() == [ref_got.get(int(c), C) if w else C for c, w in zip(chk, want)]
    nz = keys[keys != 0]
    assert len(nz) == len(set(nz.tolist()))  # no checksum in two slots
    # a slot that was empty and is a claiming key's home holds the largest checksum of those keys (they all
    # tried it in round 0)
    for b in range(C):
        home_here = [int(c) for c, hh, w in zip(chk, h, want) if w and int(hh) == b]
        if placed[b] == 0 and home_here:
            assert int(keys[b]) == max(home_here)
    # through update: same table keys, lookups find every resolved key, collisions = unresolved observing lanes
    vc = vc_static(capacity=C, bucket_slots=J, gate_stats=False, diagnostics=False)
    rec = T.Records(h=jnp.asarray(h), chk=jnp.asarray(chk), slot=slot, obs=jnp.asarray(obs),
                    V=jnp.asarray(rng.integers(0, 2, Q).astype(np.int32)))
    t1, us = _update(t0, rec, make_params(n_evict=0.0), vc, jnp.int32(1))
    assert np.array_equal(np.asarray(t1.key), ref_keys)
    _, h2 = _lookup(t1.key, jnp.asarray(h), jnp.asarray(chk), J)
    resolved = np.asarray(hit) | (got < C)
    assert int(us.collisions) == int((obs & ~resolved).sum())
    assert np.all(np.asarray(h2)[resolved])
    assert int(us.claims) == int(((placed == 0) & (ref_keys != 0)).sum())


def test_claim_contested_home_goes_in_descending_checksum_order():
    """K keys with one home on an empty table, J >= K: the largest checksum takes the home, the next the next
    slot, and so on; with J < K the smallest ones are left out (collisions)."""
    chk = np.array([17, 5, 99, 42, 8], np.uint32)
    C = 8
    lanes = np.repeat(np.arange(5), 3)  # three lanes per key
    h = np.full(len(lanes), 6, np.uint32)  # the window wraps: 6, 7, 0, 1, 2
    keys, slot = T.claim(jnp.zeros(C, jnp.uint32), jnp.asarray(h), jnp.asarray(chk[lanes]), jnp.ones(len(lanes), bool), 5)
    assert np.asarray(keys).tolist() == [17, 8, 5, 0, 0, 0, 99, 42]
    want_slot = {99: 6, 42: 7, 17: 0, 8: 1, 5: 2}
    assert np.asarray(slot).tolist() == [want_slot[int(c)] for c in chk[lanes]]
    want_slot = {99: 6, 42: 7, 17: 0, 8: 1, 5: C}  # J = 4: the smallest checksum finds no slot
    keys3, slot3 = T.claim(jnp.zeros(C, jnp.uint32), jnp.asarray(h), jnp.asarray(chk[lanes]), jnp.ones(len(lanes), bool), 4)
    assert np.asarray(slot3).tolist() == [want_slot[int(c)] for c in chk[lanes]]
    assert sorted(np.asarray(keys3).tolist()) == [0, 0, 0, 0, 8, 17, 42, 99]
