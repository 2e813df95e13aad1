"""World-space hash grid of the restir_3d cell pool: levels, keys, claims, collisions."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from restirjax.restir import hashgrid as hg


def test_level_is_monotone_in_footprint():
    fp = jnp.geomspace(1e-6, 1e3, 200)
    lv = np.asarray(hg.level_of(fp, 1e-5))
    assert np.all(np.diff(lv) >= 0) and lv[0] == 0 and lv[-1] == hg.N_LEVELS - 1


def test_keys_round_trip_and_collisions_are_detected():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(-10, 10, (5000, 3)), jnp.float32)
    level = jnp.full((5000,), 3, jnp.int32)
    base = 0.01
    keys = jnp.zeros((1 << 10,), jnp.uint32)  # far fewer buckets than cells: collisions guaranteed
    bucket, check, hit = hg.lookup(keys, x, level, base)
    assert not np.any(np.asarray(hit))  # empty table: every read misses
    keys = hg.claim(keys, bucket, check, jnp.ones(5000, bool))
    bucket, check, hit = hg.lookup(keys, x, level, base)
    hit = np.asarray(hit)
    # Every claimed bucket holds exactly one key: points of that cell hit, every other point misses.
    cells = np.asarray(hg.cell_coords(x, level, base))
    owner = {}
    for b, h, c in zip(np.asarray(bucket), np.asarray(check), map(tuple, cells)):
        if h == np.asarray(keys)[b]:
            owner.setdefault(b, set()).add(c)
    assert all(len(v) == 1 for v in owner.values())  # no silent merge of two cells
    n_cells = len(set(map(tuple, cells)))
    assert n_cells > 1024 and 0 < hit.mean() < 1  # some points collide (counted as misses)
    # A point of the same cell (shifted inside it) finds its key again.
    b2, c2, h2 = hg.lookup(keys, x + 1e-6, level, base)
    same = np.all(np.asarray(hg.cell_coords(x + 1e-6, level, base)) == cells, axis=1)
    assert np.array_equal(np.asarray(h2)[same], hit[same])


def test_claim_is_deterministic_largest_checksum_wins():
    keys = jnp.zeros((4,), jnp.uint32)
    bucket = jnp.array([1, 1, 1, 2], jnp.int32)
    check = jnp.array([7, 9, 3, 5], jnp.uint32)
    out = np.asarray(hg.claim(keys, bucket, check, jnp.array([True, True, True, False])))
    assert out.tolist() == [0, 9, 0, 0]


def test_auto_capacity_covers_the_screen_cells():
    for w, h in ((8, 8), (64, 64), (640, 480), (1920, 1080), (3840, 2160)):
        cap = hg.auto_capacity(w, h)
        cells = -(-w // 16) * -(-h // 16)
        assert cap & (cap - 1) == 0 and cap >= max(1024, 2 * cells) and (cap == 1024 or cap < 4 * cells)
    assert hg.auto_capacity(1920, 1080) == 1 << 14
