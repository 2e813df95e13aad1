"""Bad input and faults: caches that heal, counters that do not wrap.

Each cache fault is injected into a real cache made by one tiny ladder run (step 00, cornell_1al,
8x8, x1, one seed, an 8-spp reference); the next run must report it (a warning naming the file), move
it aside (``<name>.corrupt-<timestamp>``, never deleted), rebuild it and finish with ok rows.  The
template run is made once per module and copied per case, so every case re-uses the compiled frames.
"""
from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from ladder import config as lc
from ladder import steps
from ladder.config import normalize_overrides


def _compose(*overrides):
    lc.register_configs()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(steps.CONFIG_DIR), version_base="1.3"):
            return compose("ladder", overrides=normalize_overrides(list(overrides)))
    finally:
        GlobalHydra.instance().clear()


@pytest.fixture
def make_cfg():
    yield _compose
    GlobalHydra.instance().clear()


def tiny_cfg(results_dir, *extra):
    return _compose("step=0", "scene=cornell_1al", "res=8", "spp=1", "seeds=1", "warmup=0", "flip=false",
                    "reference.spp=8", "progress=false", "jax_cache=false", f"results_dir={results_dir}",
                    "name=job", *extra)


def run(results_dir, out, *extra):
    from ladder import runner

    return runner.run_step(tiny_cfg(results_dir, *extra), out)


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """One real, healthy cache: ``results/`` with its run record, record image and reference."""
    root = tmp_path_factory.mktemp("faults_template")
    s = run(root / "results", root / "out")
    assert s["rendered"] == 1 and s["failed"] == 0
    return root


@pytest.fixture
def cache(template, tmp_path):
    """A private copy of the template cache: ``(results_dir, record path, reference path)``."""
    res = tmp_path / "results"
    shutil.copytree(template / "results", res)
    (rec,) = (res / "step_00" / "runs").glob("*.json")
    (ref,) = [p for p in (res / "references" / "cornell_1al").glob("*.exr") if not p.name.endswith(".var.exr")]
    return res, rec, ref


def aside(path):
    return sorted(path.parent.glob(path.name + ".corrupt-*"))


def warned(caplog, path) -> bool:
    return any(r.levelno >= logging.WARNING and str(path) in r.getMessage() for r in caplog.records)


def rows_ok(out):
    df = pd.read_parquet(out / "metrics.parquet")
    return len(df) == 1 and df["status"].tolist() == ["ok"] and np.isfinite(df["err_pct"]).all()


# ---------------------------------------------------------------------------------------------------
# Run records

def _truncated(text):
    return text[: len(text) // 2]


def _missing_keys(text):
    d = json.loads(text)
    for k in ("config_hash", "status", "err_pct"):
        d.pop(k)
    return json.dumps(d)


def _other_hash(text):
    return json.dumps({**json.loads(text), "config_hash": "0123456789abcdef"})


RECORD_FAULTS = {
    "empty_dict": lambda t: "{}",
    "null": lambda t: "null",
    "list": lambda t: "[]",
    "string": lambda t: '"x"',
    "truncated": _truncated,
    "zero_bytes": lambda t: "",
    "missing_keys": _missing_keys,
    "other_hash": _other_hash,
}


@pytest.mark.parametrize("fault", list(RECORD_FAULTS))
def test_invalid_record_is_moved_aside_and_rerun(cache, tmp_path, caplog, fault):
    res, rec, _ref = cache
    good = rec.read_text()
    rec.write_text(RECORD_FAULTS[fault](good))
    caplog.set_level(logging.WARNING)
    s = run(res, tmp_path / "out")
    assert (s["rendered"], s["skipped"], s["failed"]) == (1, 0, 0)
    moved = aside(rec)
    assert len(moved) == 1 and moved[0].read_text() == RECORD_FAULTS[fault](good)  # kept, never deleted
    assert warned(caplog, rec)
    new = json.loads(rec.read_text())
    assert new["status"] == "ok" and new["config_hash"] == rec.stem
    assert rows_ok(tmp_path / "out")
    s2 = run(res, tmp_path / "out2")  # healed: the next run reuses it
    assert (s2["rendered"], s2["skipped"]) == (0, 1)


def test_failed_record_is_rerun_not_reused(cache, tmp_path, caplog):
    res, rec, _ref = cache
    rec.write_text(json.dumps({**json.loads(rec.read_text()), "status": "failed: 3 non-finite pixel values"}))
    caplog.set_level(logging.WARNING)
    s = run(res, tmp_path / "out")
    assert (s["rendered"], s["skipped"], s["failed"]) == (1, 0, 0)
    assert warned(caplog, rec) and json.loads(rec.read_text())["status"] == "ok"
    assert rows_ok(tmp_path / "out")


def test_unreadable_record_image_is_moved_aside_and_rerun(cache, tmp_path, caplog):
    res, rec, _ref = cache
    img = rec.with_suffix(".exr")
    img.write_bytes(b"not an exr")
    caplog.set_level(logging.WARNING)
    s = run(res, tmp_path / "out")
    assert (s["rendered"], s["skipped"]) == (1, 0)
    assert len(aside(img)) == 1 and warned(caplog, img)
    from restirjax.io import read_exr

    assert read_exr(img).shape == (8, 8, 3) and rows_ok(tmp_path / "out")


# ---------------------------------------------------------------------------------------------------
# Reference cache

def _write_black(p):
    from restirjax.io import write_exr

    write_exr(p, np.zeros((8, 8, 3), np.float32))


REFERENCE_FAULTS = {
    "truncated": lambda p, v: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "garbage": lambda p, v: p.write_bytes(b"\x00garbage\xff" * 64),
    "zero_bytes": lambda p, v: p.write_bytes(b""),
    "var_missing": lambda p, v: v.unlink(),
    "var_truncated": lambda p, v: v.write_bytes(v.read_bytes()[:40]),
    "black": lambda p, v: _write_black(p),
}


@pytest.mark.parametrize("fault", list(REFERENCE_FAULTS))
def test_bad_cached_reference_is_moved_aside_and_rerendered(cache, tmp_path, caplog, fault):
    from restirjax.io import read_exr
    from restirjax.reference import check_reference

    res, _rec, ref = cache
    var = ref.with_name(ref.name[: -len(".exr")] + ".var.exr")
    REFERENCE_FAULTS[fault](ref, var)
    caplog.set_level(logging.WARNING)
    s = run(res, tmp_path / "out", "force=true")  # force: the run needs its reference again
    assert (s["rendered"], s["failed"]) == (1, 0)
    assert len(aside(ref)) == 1 and warned(caplog, ref)  # the mean is moved aside in every case
    if fault != "var_missing":
        assert len(aside(var)) == 1
    mean, v = read_exr(ref), read_exr(var)
    check_reference(mean, v, "healed reference")
    assert mean.shape == (8, 8, 3) and rows_ok(tmp_path / "out")


# ---------------------------------------------------------------------------------------------------
# Aggregate

@pytest.mark.parametrize("fault", ["garbage", "truncated", "zero_bytes"])
def test_aggregate_skips_an_unreadable_parquet(template, tmp_path, caplog, fault):
    from ladder import aggregate

    good = template / "out" / "metrics.parquet"
    for job in ("a", "c"):
        (tmp_path / job).mkdir()
        shutil.copy(good, tmp_path / job / "metrics.parquet")
    bad = tmp_path / "b" / "metrics.parquet"
    bad.parent.mkdir()
    data = good.read_bytes()
    bad.write_bytes({"garbage": b"PAR1 garbage " * 50, "truncated": data[: len(data) // 2], "zero_bytes": b""}[fault])
    caplog.set_level(logging.WARNING)
    assert aggregate.main([str(tmp_path)]) == 0
    assert warned(caplog, bad)
    df = pd.read_parquet(tmp_path / "aggregate.parquet")
    assert len(df) == 1 and df["status"].tolist() == ["ok"]  # the two good copies, deduplicated
    assert bad.exists()  # an output, not a cache: skipped, left where it is


# ---------------------------------------------------------------------------------------------------
# Counters: 64-bit host totals

NEAR = 2**31 - 1


def test_sum_stats_is_exact_past_int32():
    import jax.numpy as jnp

    from restirjax.render import STAT_FIELDS, FrameStats, sum_stats

    frames = [FrameStats(*(jnp.int32(NEAR - i),) * len(STAT_FIELDS)) for i in range(5)]
    t = sum_stats(frames)
    want = sum(NEAR - i for i in range(5))
    assert want > 2**32
    for k in STAT_FIELDS:
        assert int(getattr(t, k)) == want and np.asarray(getattr(t, k)).dtype == np.int64


def test_render_totals_do_not_wrap(monkeypatch):
    """``render`` with a stand-in frame whose counters sit at the int32 limit: exact 64-bit totals."""
    import jax.numpy as jnp

    import restirjax.render as RR
    from restirjax.scene import load_scene

    def fake_frame(cfg, scene, accel, state, params, i):
        s = RR.FrameStats.zeros().replace(shaded=jnp.int32(NEAR), shadow_rays=jnp.int32(NEAR - 1),
                                          vis_queries=jnp.int32(NEAR), rays=jnp.int32(NEAR),
                                          pool_collisions=jnp.int32(NEAR))
        return state, jnp.ones((cfg.height, cfg.width, 3), jnp.float32), s

    monkeypatch.setattr(RR, "frame", fake_frame)
    cfg = RR.RenderConfig(width=4, height=2)
    spp = 6
    for timing in (True, False):
        r = RR.render(load_scene("cornell_1al"), cfg, spp, timing=timing)
        assert r.stats["rays"] == spp * NEAR and r.stats["shaded"] == spp * NEAR
        assert r.stats["shadow_rays"] == spp * (NEAR - 1) and r.stats["pool_collisions"] == spp * NEAR
        assert r.stats["rays_per_px"] == spp * NEAR / (8 * spp)
        assert r.stats["rays_traced_pct"] == 100.0 * (NEAR - 1) / NEAR
        np.testing.assert_array_equal(r.image, 1.0)
