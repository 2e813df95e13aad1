"""Launcher jobs on one host or many: one GPU per job, no preallocation, and what each job ran on.

``prepare_job`` runs first in every job's task (``ladder.app``), before JAX picks its devices:

* **XLA preallocation off** (``XLA_PYTHON_CLIENT_PREALLOCATE=false`` unless set) for every job of a
  launcher that may run several jobs on one host at once (joblib, submitit, Ray): a job never takes the
  memory another job on the same GPU needs.  The in-process basic launcher keeps JAX's default.
* **One GPU per job.** Ray (``num_gpus=1``) and Slurm (``gpus_per_node=1``) give each job its GPU through
  ``CUDA_VISIBLE_DEVICES``: it is kept as they set it.  joblib and submitit's local executor do not (the
  latter gives every job the same devices), so on a host with GPUs the ladder assigns one: each job process
  claims GPU slot ``job number mod #GPUs`` (a host-local lease in ``$TMPDIR/ladder-gpus-<uid>``; a slot
  already held by a live process of this host is skipped for the next free one; with more concurrent jobs
  than GPUs they share, round robin).  A process keeps the GPU of its first job (JAX initialises once).
  ``LADDER_ASSIGN_GPUS=0`` turns the assignment off.
* ``<job dir>/job.json``: host, pid, launcher, job number, ``CUDA_VISIBLE_DEVICES``, the Slurm job id or
  Ray node; the launching terminal's progress lines (``ladder.callbacks``) read it.

``gpu_count()`` counts this host's NVIDIA GPUs without initialising CUDA (``/proc/driver/nvidia/gpus``,
then ``nvidia-smi -L``; ``LADDER_GPUS`` overrides); the ``${ladder_gpus_per_job:}`` resolver (1 with GPUs,
else 0) sets ``ladder_ray``'s ``num_gpus``.
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from omegaconf import OmegaConf

log = logging.getLogger("ladder")

LOCAL_CONCURRENT = ("JoblibLauncher", "LocalLauncher")  # several jobs per host, no GPU assignment of their own
SCHEDULED = ("RayLauncher", "SlurmLauncher")  # the scheduler sets CUDA_VISIBLE_DEVICES per job
_assigned: dict = {}  # this process's GPU slot (a process keeps the GPU of its first job)


def gpu_count() -> int:
    env = os.environ.get("LADDER_GPUS")
    if env is not None and env.strip() != "":
        return max(0, int(env))
    try:
        n = len([p for p in os.listdir("/proc/driver/nvidia/gpus")])
        if n:
            return n
    except OSError:
        pass
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=20).stdout
        return sum(1 for line in out.splitlines() if line.startswith("GPU "))
    except (OSError, subprocess.SubprocessError):
        return 0


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("ladder_gpus_per_job", lambda: 1 if gpu_count() > 0 else 0, replace=True)
    _register_ray_resolvers()


def launcher_kind(hc) -> str:
    """The launcher class name (``BasicLauncher``, ``JoblibLauncher``, ``LocalLauncher``, ``SlurmLauncher``,
    ``RayLauncher``); '' outside a multirun."""
    try:
        if hc.mode is None or hc.mode.name != "MULTIRUN":
            return ""
        return str(hc.launcher._target_).rsplit(".", 1)[-1]
    except Exception:  # noqa: BLE001 - a hand-built config
        return ""


def _jax_initialised() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # noqa: BLE001 - a JAX without that private helper: assume the worst
        return True


def claim_gpu_slot(job_num: int, n_gpus: int) -> int:
    """The GPU index this process takes: slot ``job_num % n_gpus`` if free on this host, else the next
    free one, else (all held) ``job_num % n_gpus`` shared."""
    from .shared_fs import Lease

    if "slot" in _assigned:
        return _assigned["slot"]
    d = Path(tempfile.gettempdir()) / f"ladder-gpus-{os.getuid() if hasattr(os, 'getuid') else 0}"
    first = job_num % n_gpus
    slot = first
    for k in range(n_gpus):
        i = (first + k) % n_gpus
        lease = Lease(d / f"gpu{i}.lease", ttl=7 * 24 * 3600.0, what=f"gpu {i}")  # freed at exit or when the pid dies
        if lease.try_acquire():
            _assigned["lease"] = lease
            slot = i
            break
    _assigned["slot"] = slot
    return slot


def prepare_job(hc, out_dir) -> dict:
    """Set up this job's process (before JAX initialises) and write ``<out_dir>/job.json``."""
    kind = launcher_kind(hc)
    info = {"job": None, "launcher": kind or "single", "host": os_host(), "pid": os.getpid(),
            "started": time.time(), "cuda_visible_devices_given": os.environ.get("CUDA_VISIBLE_DEVICES")}
    try:
        info["job"] = int(hc.job.num)
    except Exception:  # noqa: BLE001
        pass
    if kind and kind != "BasicLauncher":
        os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    if kind in LOCAL_CONCURRENT and os.environ.get("LADDER_ASSIGN_GPUS", "1") != "0":
        n = gpu_count()
        if n > 0:
            if _jax_initialised():
                if "slot" not in _assigned:
                    log.warning("JAX already initialised in this process: cannot assign it a GPU")
            else:
                slot = claim_gpu_slot(info["job"] or 0, n)
                os.environ["CUDA_VISIBLE_DEVICES"] = str(slot)
                info["gpu_slot"] = slot
    if "slot" in _assigned:
        info["gpu_slot"] = _assigned["slot"]
    info["cuda_visible_devices"] = os.environ.get("CUDA_VISIBLE_DEVICES")
    info["xla_preallocate"] = os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE")
    for k in ("SLURM_JOB_ID", "SLURM_ARRAY_JOB_ID", "SLURM_ARRAY_TASK_ID", "SLURMD_NODENAME"):
        if os.environ.get(k):
            info[k.lower()] = os.environ[k]
    if kind == "RayLauncher" and "ray" in sys.modules:
        try:
            import ray

            ctx = ray.get_runtime_context()
            info["ray_node_id"] = ctx.get_node_id()
            info["ray_worker_id"] = ctx.get_worker_id()
            info["ray_gpu_ids"] = [str(g) for g in ray.get_gpu_ids()]
        except Exception:  # noqa: BLE001 - not inside a Ray worker after all
            pass
    try:
        from .shared_fs import atomic_write_text

        atomic_write_text(Path(out_dir) / "job.json", json.dumps(info, indent=1, default=str))
    except OSError as e:
        log.warning("cannot write %s: %s", Path(out_dir) / "job.json", e)
    patch_jax_cache()
    return info


def os_host() -> str:
    import socket

    return socket.gethostname()


def patch_jax_cache() -> None:
    """JAX's persistent compilation cache writes an entry in place (``write_bytes``): a job on another host
    could read it half-written, and two writers could interleave.  Write it atomically (host-unique temp
    name, then rename) instead; eviction-enabled caches (they take JAX's own lock) are left alone."""
    try:
        from jax._src import lru_cache
    except Exception:  # noqa: BLE001 - another JAX layout: nothing to patch
        return
    cls = getattr(lru_cache, "LRUCache", None)
    if cls is None or getattr(cls.put, "_ladder_atomic", False):
        return
    orig = cls.put
    suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)

    def put(self, key, value):
        if getattr(self, "eviction_enabled", True) or suffix is None or not getattr(self, "_is_local", False):
            return orig(self, key, value)
        if not key:
            raise ValueError("key cannot be empty")
        from .shared_fs import atomic_write_bytes

        path = Path(self.path) / f"{key}{suffix}"
        if path.exists():
            return
        atomic_write_bytes(path, value)

    put._ladder_atomic = True
    cls.put = put


def _if_local(address, value):
    """``value`` for a private local Ray (no ``address``), else None (an existing cluster has its own)."""
    return value if address in (None, "", "null", "None") else None


def _register_ray_resolvers() -> None:
    OmegaConf.register_new_resolver("ladder_if_local_ray", _if_local, replace=True)
