"""Hydra callbacks: after a multirun, one aggregate table over all of its jobs."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

log = logging.getLogger("ladder")


class AggregateCallback(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from .aggregate import write_aggregate

        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            paths = write_aggregate(sweep_dir)
        except Exception as e:  # never lose the jobs' own results over the aggregate
            log.error("aggregate over %s failed: %s", sweep_dir, e)
            return
        if paths:
            log.info("aggregate table: %s", paths[1])
