"""One results folder, many writers (ladder.shared_fs), one GPU per job (ladder.cluster), progress and
failed jobs of a multirun (ladder.callbacks), and concurrent ladder processes on one results folder.

The launchers on a real scheduler are in tests/test_distributed_launchers.py (Ray, Slurm via submitit).
"""
import json
import multiprocessing as mp
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from ladder import shared_fs as S

ROOT = Path(__file__).resolve().parents[1]
TINY = ["step=00", "scene=cornell_1al", "res=16", "spp=[1,2]", "seeds=2", "warmup=1", "reference.spp=16",
        "progress=false", "flip=false"]
# what a run's numbers are (timings and provenance differ between processes)
DETERMINISTIC = ["config_hash", "scene_used", "variant", "spp", "seed", "err_pct", "art5", "rmse", "relmse", "psnr",
                 "bias_pct", "image_hash", "stats_hash", "rays", "status"]


# ---------------------------------------------------------------------------------------------------
# Atomic writes and leases


def test_atomic_write_uses_host_unique_temp_names_and_leaves_nothing(tmp_path, monkeypatch):
    seen = []
    real = S.temp_name
    monkeypatch.setattr(S, "temp_name", lambda p: seen.append(real(p)) or seen[-1])
    S.atomic_write_text(tmp_path / "a" / "r.json", "one")
    S.atomic_write_text(tmp_path / "a" / "r.json", "two")
    assert (tmp_path / "a" / "r.json").read_text() == "two"
    assert len(set(seen)) == 2 and all(S.HOST in p.name and str(os.getpid()) in p.name for p in seen)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["r.json"]

    def boom(tmp):
        Path(tmp).write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        S.atomic_write(tmp_path / "a" / "r.json", boom)
    assert (tmp_path / "a" / "r.json").read_text() == "two"  # untouched, and no temp file left
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["r.json"]


def _hold(path, ttl, hold_s, q):
    lease = S.Lease(path, ttl=ttl)
    got = lease.try_acquire()
    q.put((os.getpid(), got, time.time()))
    if got:
        time.sleep(hold_s)
        lease.release()


def test_lease_is_exclusive_across_processes(tmp_path):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    path = tmp_path / "run.json.lease"
    procs = [ctx.Process(target=_hold, args=(path, 30.0, 2.0, q)) for _ in range(4)]
    for p in procs:
        p.start()
    got = [q.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert sum(g for _pid, g, _t in got) == 1, got
    assert not path.exists()  # released by its holder


def test_lease_is_refreshed_while_held_and_a_stale_one_is_taken_over(tmp_path):
    path = tmp_path / "x.lease"
    a = S.Lease(path, ttl=0.6)
    assert a.try_acquire()
    time.sleep(1.5)  # > ttl: the holder's thread keeps refreshing it
    b = S.Lease(path, ttl=0.6)
    assert not b.try_acquire() and a.held()
    a._stop.set()  # the holder "hangs" (no more refreshes) ...
    a._thread.join()
    time.sleep(1.0)
    assert b.try_acquire() and b.held() and not a.held()  # ... and its lease is taken over
    a.release()  # releasing a lost lease never removes the new owner's
    assert b.held()
    b.release()
    assert not path.exists() and not list(tmp_path.iterdir())


def test_lease_of_a_dead_process_on_this_host_is_taken_over_at_once(tmp_path):
    path = tmp_path / "y.lease"
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(p.stdout)
    path.write_text(json.dumps({"host": S.HOST, "pid": dead, "token": "old", "ttl": 3600}))
    lease = S.Lease(path, ttl=3600)
    assert lease.try_acquire()
    lease.release()


def test_lease_of_another_host_is_taken_over_only_after_its_ttl(tmp_path):
    path = tmp_path / "z.lease"
    path.write_text(json.dumps({"host": "other-node", "pid": 1, "token": "theirs", "ttl": 60}))
    lease = S.Lease(path, ttl=60)
    assert not lease.try_acquire()  # fresh: its owner (on a host we cannot see) is alive
    old = time.time() - 61
    os.utime(path, (old, old))  # no refresh for longer than its ttl: the owner is gone
    assert lease.try_acquire() and json.loads(path.read_text())["token"] == lease.token
    lease.release()


def _locked_increment(path, counter, n):
    for _ in range(n):
        with S.file_lock(path):
            v = int(counter.read_text()) if counter.exists() else 0
            time.sleep(0.002)
            counter.write_text(str(v + 1))


def test_file_lock_serialises_processes(tmp_path):
    ctx = mp.get_context("spawn")
    counter = tmp_path / "counter"
    procs = [ctx.Process(target=_locked_increment, args=(tmp_path / ".lock", counter, 15)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    assert int(counter.read_text()) == 45


def test_run_queue_defers_a_run_another_job_holds_and_reuses_its_record(tmp_path):
    rec = tmp_path / "h1.json"
    other = S.Lease(str(rec) + ".lease", ttl=60)
    assert other.try_acquire()
    q = S.RunQueue(["r1", "r2"], poll=0.05)
    order, got = [], {}
    for run in q:
        h = "h1" if run == "r1" else "h2"
        path = tmp_path / f"{h}.json"
        r = q.reuse(path, h, lambda: None)
        order.append((run, "later" if r is S.LATER else "render" if r is None else "reuse"))
        if r is S.LATER:
            if not rec.exists():  # the other job finishes r1 while this one renders r2
                rec.write_text(json.dumps({"config_hash": "h1", "status": "failed: x"}))
                other.release()
            continue
        got[run] = r
        if r is None:
            assert Path(str(path) + ".lease").exists()  # held while it renders
    assert order == [("r1", "later"), ("r2", "render"), ("r1", "reuse")]
    assert got["r1"]["status"] == "failed: x"  # another job's record of this sweep: as it is
    assert not list(tmp_path.glob("*.lease"))


def test_jax_cache_entries_are_written_atomically(tmp_path, monkeypatch):
    from jax._src import lru_cache

    from ladder import cluster

    cluster.patch_jax_cache()
    names = []
    real = S.temp_name
    monkeypatch.setattr(S, "temp_name", lambda p: names.append(real(p)) or names[-1])
    c = lru_cache.LRUCache(str(tmp_path), max_size=-1)
    c.put("k1", b"compiled")
    c.put("k1", b"other")  # an existing entry is kept, as JAX does
    assert c.get("k1") == b"compiled" and len(names) == 1 and S.HOST in names[0].name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k1-cache"]


# ---------------------------------------------------------------------------------------------------
# One GPU per job, no preallocation


def _prepare(env, launcher, num, out):
    code = f"""
import json, os, sys
from types import SimpleNamespace as N
from ladder import cluster
hc = N(mode=N(name="MULTIRUN"), launcher=N(_target_="x.{launcher}"), job=N(num={num}))
info = cluster.prepare_job(hc, {str(out)!r})
print(json.dumps(info))
import time; time.sleep(float(os.environ.get("HOLD", "0")))
"""
    return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **env},
                            stdout=subprocess.PIPE, text=True)


def test_local_launcher_jobs_get_one_gpu_each_and_no_preallocation(tmp_path):
    env = {"LADDER_GPUS": "2", "TMPDIR": str(tmp_path), "HOLD": "3"}
    env_clean = {k: v for k, v in os.environ.items() if k not in ("CUDA_VISIBLE_DEVICES", "XLA_PYTHON_CLIENT_PREALLOCATE")}
    old = dict(os.environ)
    os.environ.clear()
    os.environ.update(env_clean)
    try:
        # two concurrent joblib jobs with the same parity still get different GPUs (slot 0 is taken)
        ps = [_prepare(env, "JoblibLauncher", n, tmp_path / f"j{n}") for n in (0, 2)]
        infos = [json.loads(p.communicate(timeout=120)[0].strip().splitlines()[-1]) for p in ps]
        assert sorted(i["cuda_visible_devices"] for i in infos) == ["0", "1"]
        assert all(i["xla_preallocate"] == "false" for i in infos)
        assert json.loads((tmp_path / "j2" / "job.json").read_text())["job"] == 2
        # submitit's local executor gives every job the same devices: the ladder replaces them
        p = _prepare({**env, "HOLD": "0", "CUDA_VISIBLE_DEVICES": "0,1"}, "LocalLauncher", 3, tmp_path / "s3")
        assert json.loads(p.communicate(timeout=120)[0].splitlines()[-1])["cuda_visible_devices"] == "1"
        # Ray and Slurm set the job's GPU themselves: kept as they set it
        for launcher in ("RayLauncher", "SlurmLauncher"):
            p = _prepare({**env, "HOLD": "0", "CUDA_VISIBLE_DEVICES": "5"}, launcher, 0, tmp_path / launcher)
            info = json.loads(p.communicate(timeout=120)[0].splitlines()[-1])
            assert info["cuda_visible_devices"] == "5" and info["xla_preallocate"] == "false"
        # no GPUs: nothing assigned
        p = _prepare({**env, "HOLD": "0", "LADDER_GPUS": "0"}, "JoblibLauncher", 1, tmp_path / "cpu")
        assert json.loads(p.communicate(timeout=120)[0].splitlines()[-1])["cuda_visible_devices"] is None
    finally:
        os.environ.clear()
        os.environ.update(old)


def test_ray_launcher_config_gpu_and_cluster_settings(monkeypatch):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    import ladder.app  # noqa: F401  (registers the resolvers, as `python -m ladder` does)
    from ladder.config import register_configs

    register_configs()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
            for gpus, addr, want in (("0", None, (0, 78643200, "127.0.0.1")), ("4", None, (1, 78643200, "127.0.0.1")),
                                     ("4", "10.0.0.1:6379", (1, None, None))):
                monkeypatch.setenv("LADDER_GPUS", gpus)
                ov = ["step=step_00", "hydra/launcher=ladder_ray"] + ([f"hydra.launcher.ray.init.address={addr}"]
                                                                     if addr else [])
                cfg = compose("ladder", overrides=ov, return_hydra_config=True)
                ray = OmegaConf.to_container(cfg.hydra.launcher.ray, resolve=True)
                got = (ray["remote"]["num_gpus"], ray["init"]["object_store_memory"], ray["init"]["_node_ip_address"])
                assert got == want, (gpus, addr, got)
    finally:
        GlobalHydra.instance().clear()


# ---------------------------------------------------------------------------------------------------
# Progress lines and the failed jobs' summary


def test_failed_jobs_are_listed_with_their_logs(tmp_path, capsys):
    from ladder import callbacks as CB

    sweep = tmp_path / "multirun_x"
    for n, summary in (("0", {"failed": 0, "headline_err_pct": 4.2, "total": 1, "rendered": 1, "skipped": 0,
                              "wall_s": 1.0}), ("1", None), ("2", {"failed": 2, "total": 2})):
        d = sweep / n
        d.mkdir(parents=True)
        (d / "ladder.log").write_text("...")
        (d / "job.json").write_text(json.dumps({"host": "node7", "pid": 12, "cuda_visible_devices": "3"}))
        if summary is not None:
            (d / "summary.json").write_text(json.dumps(summary))
    bad = CB.report_failed(sweep, 4)
    err = capsys.readouterr().err
    assert [b[0] for b in bad] == ["1", "2", "3"]
    assert "3 of 4 job(s) did not finish cleanly" in err and f"log: {sweep / '1' / 'ladder.log'}" in err
    assert "job 3: never started" in err and "job 2: 2 run(s) failed" in err
    line = CB.job_line(sweep / "0", 4)
    assert line.startswith("[ladder] job 0/4 done:") and "err% 4.20" in line and "host node7 pid 12" in line
    assert "CUDA_VISIBLE_DEVICES=3" in line


def test_progress_watcher_prints_one_line_per_finished_job(tmp_path):
    import io

    from ladder.callbacks import ProgressWatcher

    sweep = tmp_path / "s"
    (sweep / "0").mkdir(parents=True)
    (sweep / "0" / "summary.json").write_text(json.dumps({"failed": 0}))  # an earlier sweep's job: not reported
    out = io.StringIO()
    w = ProgressWatcher(sweep, 2, period=0.05, stream=out).start()
    (sweep / "1").mkdir()
    (sweep / "1" / "summary.json").write_text(json.dumps({"failed": 0, "headline_err_pct": 1.5}))
    time.sleep(0.5)
    w.stop()
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("[ladder] job 1/2 done") and "err% 1.50" in lines[0]


# ---------------------------------------------------------------------------------------------------
# Concurrent ladder processes on one results folder


def _env(results):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["RESTIRJAX_RESULTS"] = str(results)
    env.pop("RESTIRJAX_ASSETS", None)
    return env


def _ladder(results, jax_cache, *args):
    cmd = [sys.executable, "-m", "ladder", *args, f"results_dir={results}", f"jax_cache_dir={jax_cache}"]
    return subprocess.Popen(cmd, cwd=ROOT, env=_env(results), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


@pytest.mark.slow
def test_concurrent_jobs_render_each_run_once_and_aggregate_to_the_single_process_table(tmp_path):
    jc = tmp_path / "jax_cache"
    shared, single = tmp_path / "shared", tmp_path / "single"
    t0 = time.time()
    ps = [_ladder(shared, jc, *TINY, f"name=w{i}") for i in range(3)]
    outs = [p.communicate(timeout=500)[0] for p in ps]
    wall = time.time() - t0
    for p, o in zip(ps, outs):
        assert p.returncode == 0, o[-3000:]
    s = _ladder(single, jc, *TINY, "name=one")
    so = s.communicate(timeout=300)[0]
    assert s.returncode == 0, so[-3000:]
    print(f"3 concurrent jobs: {wall:.1f} s")
    # every run rendered exactly once over the three jobs (one log line per rendered run)
    rendered = [m for o in outs for m in re.findall(r"cornell_1al vanilla x(\d) seed (\d): err%.*\[([0-9a-f]{16})\]", o)]
    assert len(rendered) == 4 and len({h for *_x, h in rendered}) == 4, rendered
    sums = [json.loads((shared / "step_00" / f"w{i}" / "summary.json").read_text()) for i in range(3)]
    assert sum(x["rendered"] for x in sums) == 4 and all(x["total"] == 4 and x["failed"] == 0 for x in sums)
    # one reference, built once (the others waited for it), never a half-written file left behind
    assert sum(o.count("reference cornell_1al rendered") for o in outs) == 1
    ref_dir = shared / "references" / "cornell_1al"
    assert sorted(p.suffix for p in ref_dir.iterdir()) == [".exr", ".exr", ".json"]
    assert not list((shared / "step_00" / "runs").glob("*.lease")) and not list(shared.rglob("*.tmp"))
    # each job's table has every run; the aggregate over all three equals the single process's rows
    from ladder.aggregate import collect

    one = pd.read_parquet(single / "step_00" / "one" / "metrics.parquet")
    for i in range(3):
        mine = pd.read_parquet(shared / "step_00" / f"w{i}" / "metrics.parquet")
        assert sorted(mine["config_hash"]) == sorted(one["config_hash"])
    agg = collect(shared / "step_00")
    key = lambda d: d[DETERMINISTIC].sort_values("config_hash").reset_index(drop=True)  # noqa: E731
    pd.testing.assert_frame_equal(key(agg), key(one))


def test_expected_jobs_counts_the_basic_sweepers_expansion():
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import open_dict

    from ladder.callbacks import expected_jobs
    from ladder.config import register_configs

    register_configs()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
            cfg = compose("ladder", overrides=["step=step_00"], return_hydra_config=True)
    finally:
        GlobalHydra.instance().clear()
    with open_dict(cfg):
        cfg.hydra.overrides.task = ["step=step_00", "spp=1,2,4", "scene=cornell_1al,cornell_3al"]
    assert expected_jobs(cfg) == 6
    with open_dict(cfg):
        cfg.hydra.sweeper._target_ = "hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper"
    assert expected_jobs(cfg) is None  # another sweeper decides its own number of trials
