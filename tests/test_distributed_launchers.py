"""The ladder's cluster launchers end to end: Ray against a Ray cluster the test starts (a head and a
worker node on 127.0.0.1), and Slurm through submitit against a stand-in ``sbatch``/``srun``/``sacct``
(the same submitit code path, the sbatch script included; the stand-in runs the array's tasks on this
host, at most ``%N`` at once).  Plus the sbatch script ``ladder_slurm`` generates, checked line by line.
"""
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["step=00", "scene=cornell_1al", "res=16", "seeds=1", "warmup=1", "reference.spp=16", "progress=false",
        "flip=false"]


def _env(results, **extra):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["RESTIRJAX_RESULTS"] = str(results)
    env.pop("RESTIRJAX_ASSETS", None)
    env.update(extra)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _check_sweep(sweep: Path, n: int) -> list[dict]:
    jobs = sorted(p.parent.name for p in sweep.glob("*/metrics.parquet"))
    assert jobs == [str(i) for i in range(n)], jobs
    agg = pd.read_parquet(sweep / "aggregate.parquet")
    assert sorted(agg["spp"]) == [1, 2][:n] and (agg["status"] == "ok").all()
    assert agg["job_dir"].nunique() == n  # the aggregate covers every job
    return [json.loads((sweep / str(i) / "job.json").read_text()) for i in range(n)]


# ---------------------------------------------------------------------------------------------------
# Ray


ray_missing = (shutil.which("ray", path=str(Path(sys.executable).parent)) is None
               or __import__("importlib").util.find_spec("hydra_plugins.hydra_ray_launcher") is None)


@pytest.fixture
def ray_cluster(tmp_path):
    """A Ray head (1 CPU) and a worker node (1 CPU) on 127.0.0.1, stopped (their process groups) after."""
    ray = str(Path(sys.executable).parent / "ray")
    # RAY_AUTH_MODE=disabled: this loopback cluster must not depend on the machine's ~/.ray/auth_token (Ray 2.61's
    # token authentication: `ray start --head` aborts without a token, and on a fresh machine whether one exists
    # depended on the test order: another test's bare ray.init() creates it; seen in a CI rehearsal)
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}
    common = ["--num-cpus=1", "--num-gpus=0", "--node-ip-address=127.0.0.1", "--disable-usage-stats", "--block"]
    procs, temps = [], []
    try:
        # a head that exits at start (seen once in a CI rehearsal under load: a port taken between _free_port and
        # the bind is one way) is retried on a fresh port, twice; its log is in the failure message
        for attempt in range(3):
            port = _free_port()
            temp = Path("/tmp") / f"ray-ladder-{os.getpid()}-{port}"  # short: Ray's socket paths must fit 107 bytes
            temps.append(temp)
            log = tmp_path / f"ray-head-{attempt}.log"
            with open(log, "wb") as fh:
                head = subprocess.Popen([ray, "start", "--head", f"--port={port}", "--include-dashboard=false",
                                         f"--temp-dir={temp}", *common], env=env, start_new_session=True,
                                        stdout=fh, stderr=subprocess.STDOUT)
            procs.append(head)
            addr = f"127.0.0.1:{port}"
            deadline = time.time() + 120
            while head.poll() is None and \
                    subprocess.run([ray, "status", f"--address={addr}"], env=env, capture_output=True).returncode != 0:
                assert time.time() < deadline, "the Ray head did not come up in 120 s"
                time.sleep(1)
            if head.poll() is None:
                break
            procs.pop()
        else:
            raise AssertionError(f"the Ray head exited at start 3 times; last log:\n{log.read_text()[-2000:]}")
        procs.append(subprocess.Popen([ray, "start", f"--address={addr}", *common], env=env, start_new_session=True,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        while "2 node" not in _nodes(ray, addr, env):
            assert time.time() < deadline, "the Ray worker node did not join"
            time.sleep(1)
        yield addr
    finally:
        for p in reversed(procs):
            with __import__("contextlib").suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        deadline = time.time() + 10  # `ray start --block` stops its node on SIGTERM; what is left after 10 s is killed
        for p in reversed(procs):
            try:
                p.wait(timeout=max(0.1, deadline - time.time()))
            except subprocess.TimeoutExpired:
                pass
            with __import__("contextlib").suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)
        for temp in temps:
            shutil.rmtree(temp, ignore_errors=True)


def _nodes(ray, addr, env) -> str:
    code = (f"import ray; ray.init(address={addr!r}, _node_ip_address='127.0.0.1', logging_level='error'); "
            "print(len([n for n in ray.nodes() if n['Alive']]), 'node')")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120).stdout


@pytest.mark.slow
@pytest.mark.skipif(ray_missing, reason="ray / hydra-ray-launcher not installed (extra `ray`)")
def test_ray_cluster_two_jobs_on_two_workers(tmp_path, ray_cluster):
    t0 = time.time()
    cmd = [sys.executable, "-m", "ladder", "-m", "hydra/launcher=ladder_ray",
           f"hydra.launcher.ray.init.address={ray_cluster}", "hydra.launcher.ray.init._node_ip_address=127.0.0.1",
           *TINY, "spp=1,2", "name=ray", f"results_dir={tmp_path}", f"jax_cache_dir={tmp_path / 'jc'}"]
    p = subprocess.run(cmd, cwd=ROOT, env=_env(tmp_path, RAY_AUTH_MODE="disabled"), capture_output=True, text=True,
                       timeout=500)
    print(f"ray sweep: {time.time() - t0:.1f} s")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    infos = _check_sweep(tmp_path / "step_00" / "multirun_ray", 2)
    assert all(i["launcher"] == "RayLauncher" and i["xla_preallocate"] == "false" for i in infos)
    assert len({i["ray_node_id"] for i in infos}) == 2  # one job on each node (each has one CPU)
    assert len({i["pid"] for i in infos}) == 2 and os.getpid() not in {i["pid"] for i in infos}
    err = p.stderr
    assert err.count("[ladder] job ") == 2 and "[ladder] all 2 job(s) finished" in err  # launching terminal


# ---------------------------------------------------------------------------------------------------
# Slurm through submitit

FAKE_SLURM = {
    # sbatch SCRIPT: record the script, start the array's tasks in the background, print the job id
    "sbatch": r'''
import os, re, subprocess, sys
from pathlib import Path
d = Path(os.environ["FAKE_SLURM_DIR"]); d.mkdir(parents=True, exist_ok=True)
script = Path(sys.argv[-1]).read_text()
n = len(list(d.glob("job_*.sh"))) + 1000
(d / f"job_{n}.sh").write_text(script)
subprocess.Popen([sys.executable, str(Path(__file__).with_name("slurm_run.py")), str(n), str(d / f"job_{n}.sh")],
                 start_new_session=True, stdout=subprocess.DEVNULL, stderr=open(d / f"run_{n}.err", "w"))
print(f"Submitted batch job {n}")
''',
    "slurm_run.py": r'''
import os, re, socket, subprocess, sys, time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
jid, script = sys.argv[1], Path(sys.argv[2])
d = script.parent
text = script.read_text()
m = re.search(r"^#SBATCH --array=(\d+)-(\d+)(?:%(\d+))?$", text, re.M)
lo, hi, par = (int(m.group(1)), int(m.group(2)), int(m.group(3) or 1)) if m else (0, 0, 1)
array = m is not None
def state(i, s):
    (d / f"state_{jid}_{i}").write_text(s)
for i in range(lo, hi + 1):
    state(i, "PENDING")
def task(i):
    state(i, "RUNNING")
    env = dict(os.environ, SLURM_JOB_ID=str(int(jid) + 1 + i), SLURM_NTASKS="1", SLURM_PROCID="0", SLURM_LOCALID="0",
               SLURM_JOB_NUM_NODES="1", SLURM_NODEID="0", SLURM_JOB_NODELIST=socket.gethostname(),
               SLURMD_NODENAME=socket.gethostname())
    if array:
        env.update(SLURM_ARRAY_JOB_ID=jid, SLURM_ARRAY_TASK_ID=str(i))
    else:
        env["SLURM_JOB_ID"] = jid
    rc = subprocess.run(["bash", str(script)], env=env).returncode
    state(i, "COMPLETED" if rc == 0 else "FAILED")
with ThreadPoolExecutor(par) as ex:
    list(ex.map(task, range(lo, hi + 1)))
''',
    # srun [opts] CMD...: the task's stdout/stderr go to --output/--error (%A %a %j %t expanded)
    "srun": r'''
import os, subprocess, sys
args, out, err = sys.argv[1:], None, None
def expand(p):
    e = os.environ
    return (p.replace("%A", e.get("SLURM_ARRAY_JOB_ID", e.get("SLURM_JOB_ID", ""))).replace("%a", e.get("SLURM_ARRAY_TASK_ID", "0"))
             .replace("%j", e.get("SLURM_JOB_ID", "")).replace("%t", "0"))
while args and args[0].startswith("-"):
    a = args.pop(0)
    if a in ("--output", "-o"): out = expand(args.pop(0))
    elif a in ("--error", "-e"): err = expand(args.pop(0))
    elif a.startswith("--output="): out = expand(a.split("=", 1)[1])
    elif a.startswith("--error="): err = expand(a.split("=", 1)[1])
fo = open(out, "a") if out else None
fe = open(err, "a") if err else fo
sys.exit(subprocess.run(args, stdout=fo, stderr=fe).returncode)
''',
    # sacct -o JobID,State,NodeList --parsable2 -j ID ...: the tasks' states
    "sacct": r'''
import os, sys
from pathlib import Path
d = Path(os.environ["FAKE_SLURM_DIR"])
ids = [sys.argv[i + 1] for i, a in enumerate(sys.argv) if a == "-j"]
print("JobID|State|NodeList")
for jid in ids:
    for f in sorted(d.glob(f"state_{jid}_*")):
        i = f.name.rsplit("_", 1)[1]
        print(f"{jid}_{i}|{f.read_text().strip()}|localhost")
''',
    "scancel": "import sys; sys.exit(0)\n",
}


@pytest.fixture
def fake_slurm(tmp_path):
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for name, body in FAKE_SLURM.items():
        p = bindir / name
        p.write_text(f"#!{sys.executable}\n" + textwrap.dedent(body).lstrip())
        p.chmod(0o755)
    return bindir, tmp_path / "slurm"


@pytest.mark.slow
def test_slurm_through_submitit_end_to_end(tmp_path, fake_slurm):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    bindir, sdir = fake_slurm
    env = _env(tmp_path, PATH=f"{bindir}{os.pathsep}{os.environ['PATH']}", FAKE_SLURM_DIR=str(sdir))
    t0 = time.time()
    cmd = [sys.executable, "-m", "ladder", "-m", "hydra/launcher=ladder_slurm", "hydra.launcher.partition=gpu",
           "hydra.launcher.array_parallelism=2", "hydra.launcher.timeout_min=10", *TINY, "spp=1,2", "name=slurm",
           f"results_dir={tmp_path}", f"jax_cache_dir={tmp_path / 'jc'}"]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=500)
    print(f"slurm (submitit, stand-in sbatch) sweep: {time.time() - t0:.1f} s")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    infos = _check_sweep(tmp_path / "step_00" / "multirun_slurm", 2)
    (script,) = sdir.glob("job_*.sh")
    text = script.read_text()
    for line in ("#SBATCH --partition=gpu", "#SBATCH --array=0-1%2", "#SBATCH --gpus-per-node=1",
                 "#SBATCH --time=10", "#SBATCH --cpus-per-task=8", "export XLA_PYTHON_CLIENT_PREALLOCATE=false"):
        assert line in text.splitlines(), (line, text)
    jid = script.stem.split("_")[1]
    assert sorted(i["slurm_array_task_id"] for i in infos) == ["0", "1"]
    assert {i["slurm_array_job_id"] for i in infos} == {jid} and all(i["launcher"] == "SlurmLauncher" for i in infos)
    assert p.stderr.count("[ladder] job ") == 2 and "[ladder] all 2 job(s) finished" in p.stderr


def test_ladder_slurm_sbatch_script(tmp_path, fake_slurm, monkeypatch):
    """The script the ladder_slurm launcher submits, through the launcher's own parameter mapping
    (sbatch is not called): partition, account, gres or gpus, time, memory, array parallelism, setup."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    import submitit
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    from ladder.config import register_configs

    bindir, _ = fake_slurm
    monkeypatch.setenv("PATH", f"{bindir}{os.pathsep}{os.environ['PATH']}")  # `srun` must exist
    scripts = []

    class Captured(Exception):
        pass

    def capture(self, command):
        scripts.append(self._make_submission_file_text(command, "uid"))
        raise Captured

    monkeypatch.setattr(submitit.SlurmExecutor, "_submit_command", capture)
    register_configs()

    def script(*ov):
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
            cfg = compose("ladder", overrides=["step=step_00", f"results_dir={tmp_path}", "name=s",
                                               "hydra/launcher=ladder_slurm", *ov], return_hydra_config=True)
        GlobalHydra.instance().clear()
        from hydra.core.hydra_config import HydraConfig

        HydraConfig.instance().set_config(cfg)
        launcher = instantiate(cfg.hydra.launcher)
        launcher.config, launcher.hydra_context, launcher.task_function = cfg, None, None
        with pytest.raises(Captured):
            launcher.launch([[f"spp={s}"] for s in (1, 4, 16)], initial_job_idx=0)
        return scripts[-1].splitlines()

    lines = script()
    for want in ("#SBATCH --array=0-2%3", "#SBATCH --gpus-per-node=1", "#SBATCH --time=120", "#SBATCH --mem=64GB",
                 "#SBATCH --cpus-per-task=8", "#SBATCH --ntasks-per-node=1", "#SBATCH --nodes=1",
                 "export XLA_PYTHON_CLIENT_PREALLOCATE=false"):
        assert want in lines, (want, lines)
    assert not any(x.startswith("#SBATCH --partition") for x in lines)  # none unless set
    assert any(x.startswith("srun ") and "submitit.core._submit" in x for x in lines)
    setup = lines.index("# setup")
    assert setup < next(i for i, x in enumerate(lines) if x.startswith("srun "))  # setup runs before the job
    lines = script("hydra.launcher.partition=gpu", "hydra.launcher.account=render", "hydra.launcher.gpus_per_node=null",
                   "hydra.launcher.gres=gpu:a100:1", "hydra.launcher.array_parallelism=2",
                   "hydra.launcher.timeout_min=30", "hydra.launcher.setup=[module load cuda/12]")
    for want in ("#SBATCH --partition=gpu", "#SBATCH --account=render", "#SBATCH --gres=gpu:a100:1",
                 "#SBATCH --array=0-2%2", "#SBATCH --time=30", "module load cuda/12"):
        assert want in lines, (want, lines)
    assert not any(x.startswith("#SBATCH --gpus-per-node") for x in lines)


# ---------------------------------------------------------------------------------------------------
# joblib: two concurrent jobs sharing a run


@pytest.mark.slow
def test_joblib_jobs_sharing_a_run_render_it_once(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    t0 = time.time()
    cmd = [sys.executable, "-m", "ladder", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", *TINY,
           "spp=[1,2],[2,4]", "name=jl", f"results_dir={tmp_path}", f"jax_cache_dir={tmp_path / 'jc'}"]
    p = subprocess.run(cmd, cwd=ROOT, env=_env(tmp_path), capture_output=True, text=True, timeout=500)
    print(f"joblib sweep (2 jobs, 1 shared run): {time.time() - t0:.1f} s")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    sweep = tmp_path / "step_00" / "multirun_jl"
    sums = [json.loads((sweep / str(i) / "summary.json").read_text()) for i in range(2)]
    assert [s["total"] for s in sums] == [2, 2] and sum(s["rendered"] for s in sums) == 3  # x2 once, not twice
    infos = [json.loads((sweep / str(i) / "job.json").read_text()) for i in range(2)]
    assert all(i["launcher"] == "JoblibLauncher" and i["xla_preallocate"] == "false" for i in infos)
    agg = pd.read_parquet(sweep / "aggregate.parquet")
    assert sorted(agg["spp"]) == [1, 2, 4] and agg["config_hash"].is_unique
    assert p.stderr.count("[ladder] job ") == 2 and "[ladder] all 2 job(s) finished" in p.stderr


@pytest.mark.slow
def test_a_killed_job_is_reported_with_its_log(tmp_path):
    """A job whose process dies (SIGKILL: the OOM killer, a lost node) ends the multirun; the launching
    terminal still lists the jobs that did not finish, each with its log file."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    args = [a for a in TINY if not a.startswith("warmup=")] + ["warmup=400"]
    cmd = [sys.executable, "-m", "ladder", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", *args,
           "spp=1,2", "name=kill", f"results_dir={tmp_path}", f"jax_cache_dir={tmp_path / 'jc'}"]
    p = subprocess.Popen(cmd, cwd=ROOT, env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    job = tmp_path / "step_00" / "multirun_kill" / "1" / "job.json"
    deadline = time.time() + 300
    while not job.exists() and p.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    assert job.exists(), "job 1 never started"
    time.sleep(1)
    os.kill(json.loads(job.read_text())["pid"], signal.SIGKILL)
    _out, err = p.communicate(timeout=300)
    assert p.returncode != 0
    assert "job(s) did not finish cleanly (the multirun stopped early)" in err, err[-3000:]
    assert "job 1: did not finish" in err and f"log: {job.parent / 'ladder.log'}" in err
