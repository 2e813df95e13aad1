"""Image I/O: float32 EXR (ZIP) and sRGB PNG previews, written atomically."""
from .cache import move_aside
from .exr import ImageReadError, read_exr, write_exr, write_png

__all__ = ["ImageReadError", "move_aside", "read_exr", "write_exr", "write_png"]
