"""Binary PLY point clouds, written atomically."""

from __future__ import annotations

import os

import numpy as np

from ..core.files import write_bytes_atomic


def write_ply(path: str | os.PathLike, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY with float x, y, z and uchar red, green, blue; atomic."""
    n = len(points)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.empty(n, dtype=fields)
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    if colors is not None:
        rec["red"], rec["green"], rec["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    props = "".join(f"property {'float' if t == '<f4' else 'uchar'} {name}\n" for name, t in fields)
    header = f"ply\nformat binary_little_endian 1.0\ncomment made by rgbd-repair\nelement vertex {n}\n{props}end_header\n"
    write_bytes_atomic(path, header.encode() + rec.tobytes())
