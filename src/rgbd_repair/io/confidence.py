"""The confidence map: the expected absolute error of each fill, written beside a repaired depth.

A 16-bit PNG holds millimetres: measured pixels 0, every fill at least 1 mm (an error under half a
millimetre rounds up to 1 so that it still reads as a fill), at most 65.535 m. ``.npy`` and ``.pfm``
hold float32 metres as computed (0 at measured pixels). It is written atomically, never through the depth writer's range
checks: an error map is not depth.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import RgbdError
from ..core.files import write_bytes_atomic
from .depth import write_depth

__all__ = ["CONFIDENCE_SUFFIXES", "error_to_mm", "write_error"]

CONFIDENCE_SUFFIXES = (".png", ".npy", ".pfm")


def error_to_mm(error: np.ndarray, filled: np.ndarray | None = None) -> np.ndarray:
    """The error map as uint16 millimetres: 0 where nothing was filled, else 1..65535 (rounded, clamped)."""
    e = np.nan_to_num(np.asarray(error, np.float64), nan=0.0, posinf=65.535, neginf=0.0)
    fill = (e > 0) if filled is None else np.asarray(filled, bool)
    mm = np.clip(np.rint(e * 1000.0), 1, 65535)
    return np.where(fill, mm, 0).astype(np.uint16)


def write_error(path: str | os.PathLike, error: np.ndarray, filled: np.ndarray | None = None) -> None:
    """Write ``error`` (metres; ``filled``: the filled pixels, default where the error is above 0)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".npy", ".pfm"):
        write_depth(path, np.asarray(error, np.float32), "float_m")
    elif suffix == ".png":
        ok, buf = cv2.imencode(".png", error_to_mm(error, filled))
        if not ok:
            raise RgbdError(f"{path}: OpenCV could not encode the confidence map")
        write_bytes_atomic(path, buf.tobytes())
    else:
        raise RgbdError(f"{path}: the confidence is written as .png (16-bit mm), .npy or .pfm (float metres); "
                        "choose one of those extensions")

