"""Image metrics (DESIGN.md §7): Oklab ΔE err%, art5, RMSE, relMSE, PSNR, LDR-FLIP."""
from .color import display, srgb_decode, srgb_encode
from .image import ART_THRESHOLD, METRIC_KEYS, RELMSE_EPS, compute_metrics, flip_ldr, nonfinite_count
from .oklab import delta_e_ok, oklab

__all__ = [
    "ART_THRESHOLD",
    "METRIC_KEYS",
    "RELMSE_EPS",
    "compute_metrics",
    "delta_e_ok",
    "display",
    "flip_ldr",
    "nonfinite_count",
    "oklab",
    "srgb_decode",
    "srgb_encode",
]
