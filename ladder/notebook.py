"""What the notebooks in ``notebooks/`` share: the finished runs under a results folder and the plots folder."""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from .aggregate import collect


def load_finished(results, plots: str = "") -> tuple[pd.DataFrame, Path]:
    """``(runs, plots_dir)``: every ``metrics.parquet`` below ``results`` (one row per run, duplicate config
    hashes dropped, failed runs left out) and ``plots`` (default ``<results>/plots``), created."""
    root = Path(results)
    df = collect(root)
    assert not df.empty, f"no metrics.parquet under {root}"
    if "status" in df:
        df = df[df["status"] == "ok"]
    out = Path(plots) if plots else root / "plots"
    out.mkdir(parents=True, exist_ok=True)
    return df, out
