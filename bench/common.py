"""Shared helpers of the benchmark scripts: device header, default resolution, Markdown output."""
from __future__ import annotations

import jax


def device_line(extra: str = "") -> str:
    dev = jax.devices()[0]
    return f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}" + (f", {extra}" if extra else "")


def resolution(res: str | None) -> tuple[int, int]:
    """``WxH``; default 256x256 on the CPU, 1920x1080 on a GPU."""
    res = res or ("256x256" if jax.devices()[0].platform == "cpu" else "1920x1080")
    w, h = (int(v) for v in res.lower().split("x"))
    return w, h


def start_table(lines: list[str], header: list[str]) -> list[str]:
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    print("\n".join(lines), flush=True)
    return lines


def add_row(lines: list[str], row: str) -> None:
    lines.append(row)
    print(row, flush=True)


def write(lines: list[str], out: str | None) -> None:
    if out:
        with open(out, "w") as f:
            f.write("\n".join(lines) + "\n")
