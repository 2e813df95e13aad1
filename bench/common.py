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


def pt_vertex_rays(stats: dict, b: int) -> str:
    """pt's rays/px at x_1 / x_2 / … / x_{b+1} (shadow + BSDF rays of each vertex, ``render.pt_bounce_stats``)."""
    return " / ".join(f"{stats[f'pt_rays_per_px_b{k}']:.3f}" for k in range(b + 1))


def peak_mib() -> str:
    """The device's peak memory in use so far in this process, MiB (``—`` where the backend reports none)."""
    dev = jax.devices()[0]
    mem = (dev.memory_stats() or {}).get("peak_bytes_in_use") if hasattr(dev, "memory_stats") else None
    return f"{mem / 2**20:.0f}" if mem else "—"
