"""The Hydra task: one job = one step (or one point of a ``-m`` sweep) through ``runner.run_step``.

Returns the job's headline metric (mean err% at x4, or the largest spp) so a sweeper can optimise
it; the full summary is in the job's ``summary.json``.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from .cluster import prepare_job, register_resolvers
from .config import LadderConfigError, StepUnavailable, register_configs

log = logging.getLogger("ladder")
EXIT_CONFIG = 2  # bad config value (names key, value, allowed range)
EXIT_UNAVAILABLE = 3  # the step (or its baseline) is not implemented here
EXIT_FAILED_RUNS = 1  # some run failed (e.g. non-finite pixels); its record says why
EXIT_IO = 4  # an output (the results folder, a record, an image) cannot be written

state = {"job_started": False, "refused": 0, "failed": 0}  # this process's jobs

register_configs()
register_resolvers()  # ${ladder_gpus_per_job:} (ladder_ray's num_gpus)
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="ladder")
def app(cfg: DictConfig):
    state["job_started"] = True
    hc = HydraConfig.get()
    multirun = hc.mode is not None and hc.mode.name == "MULTIRUN"
    prepare_job(hc, hc.runtime.output_dir)  # before JAX initialises: its GPU, no preallocation, job.json
    from restirjax.reference import InvalidReference

    from .runner import run_step

    try:
        summary = run_step(cfg, hc.runtime.output_dir)
    except InvalidReference as e:  # a broken scene: its reference is black, constant or non-finite
        print(f"ladder: reference rejected: {e}", file=sys.stderr)
        if multirun:
            log.error("%s", e)
            state["failed"] += 1
            return float("nan")
        sys.exit(EXIT_FAILED_RUNS)
    except LadderConfigError as e:
        print(f"ladder: config error: {e}", file=sys.stderr)
        sys.exit(EXIT_CONFIG)
    except OSError as e:  # a read-only or full results folder: not a config error
        print(f"ladder: I/O error: {e}", file=sys.stderr)
        sys.exit(EXIT_IO)
    except StepUnavailable as e:
        print(f"ladder: {e}", file=sys.stderr)
        if multirun:  # one unavailable step (e.g. `-m step=glob(*)`) must not end the other jobs
            log.error("%s", e)
            state["refused"] += 1
            return float("nan")
        sys.exit(EXIT_UNAVAILABLE)
    if summary["failed"]:
        state["failed"] += 1
        log.error("%d run(s) failed; see tables.md and the records", summary["failed"])
        if not multirun:
            sys.exit(EXIT_FAILED_RUNS)
    return summary["headline_err_pct"]  # mean err% at the headline spp: what an Optuna sweeper minimises
