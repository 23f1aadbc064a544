"""PNG frames: bytes for a VLM request, files for a person to look at."""

from __future__ import annotations

import base64
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from moedp.atomic import atomic_path


def png_bytes(frame: np.ndarray) -> bytes:
    return iio.imwrite("<bytes>", np.asarray(frame, dtype=np.uint8), extension=".png")


def png_data_url(frame: np.ndarray) -> str:
    return "data:image/png;base64," + base64.b64encode(png_bytes(frame)).decode("ascii")


def save_png(frame: np.ndarray, path: str | Path) -> Path:
    """Write atomically, so an image viewer that reloads the file never reads half of it."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(png_bytes(frame))
    return path
