"""Camera trajectories: TUM's ``timestamp tx ty tz qx qy qz qw`` lines and 4x4 camera-to-world matrices."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ...core.errors import RgbdError
from ...core.files import write_bytes_atomic

POSE_MAX_DT = 0.020   # TUM's associate.py practice


def quaternion_to_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """3x3 rotation of a unit quaternion (x, y, z, w: TUM's order)."""
    q = np.array([qw, qx, qy, qz], np.float64)
    n = np.linalg.norm(q)
    if n == 0:
        raise RgbdError("zero quaternion in the trajectory")
    w, x, y, z = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_trajectory(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A TUM trajectory (``timestamp tx ty tz qx qy qz qw`` a line): ``(times (N,), poses (N,4,4))``."""
    path = Path(path)
    ts, poses = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        v = line.split()
        try:
            t, tx, ty, tz, qx, qy, qz, qw = map(float, v[:8])
        except ValueError:
            raise RgbdError(f"{path}:{n}: expected 'timestamp tx ty tz qx qy qz qw' (TUM trajectory)") from None
        T = np.eye(4)
        T[:3, :3] = quaternion_to_matrix(qx, qy, qz, qw)
        T[:3, 3] = (tx, ty, tz)
        ts.append(t)
        poses.append(T)
    if not ts:
        raise RgbdError(f"{path}: no poses in the trajectory file")
    order = np.argsort(ts)
    return np.asarray(ts)[order], np.asarray(poses)[order]


def nearest_pose(times: np.ndarray, poses: np.ndarray, t: float, max_dt: float = POSE_MAX_DT) -> np.ndarray | None:
    i = int(np.searchsorted(times, t))
    best = min((j for j in (i - 1, i) if 0 <= j < len(times)), key=lambda j: abs(times[j] - t))
    return poses[best].copy() if abs(times[best] - t) < max_dt else None


def write_trajectory(path: str | os.PathLike, stamps: list[float], poses: list[np.ndarray]) -> None:
    """A TUM trajectory file (atomic)."""


    lines = ["# timestamp tx ty tz qx qy qz qw (camera to world, metres)"]
    for t, T in zip(stamps, poses):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
        lines.append(f"{t:.6f} " + " ".join(f"{v:.6f}" for v in (*T[:3, 3], *q)))
    write_bytes_atomic(path, ("\n".join(lines) + "\n").encode())
