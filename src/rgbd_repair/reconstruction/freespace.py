"""Measured free space: what a camera's measured depth says is empty.

A fill that lies in front of a measured surface in some view (that camera saw past it) is wrong
whatever the TSDF averaged there: :func:`seen_through` finds such points. The views keep the
measured depth at a quarter of its size, each cell the nearest of its measured pixels (so a point
by a depth edge is never called empty on the background's word)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.geometry import Intrinsics

STRIDE = 4          # the views' depth is kept at 1/STRIDE of the frame's size
MAX_VIEWS = 1024    # past this many, every other view is let go (a long sequence's memory stays bounded)


def min_pool(depth: np.ndarray, k: int = STRIDE) -> np.ndarray:
    """The nearest measured depth (> 0) of each k x k cell, 0 where the cell has none."""
    h, w = depth.shape
    d = depth[: h - h % k, : w - w % k].astype(np.float32)
    d = np.where(d > 0, d, np.inf).reshape(h // k, k, w // k, k).min(axis=(1, 3))
    return np.where(np.isfinite(d), d, 0.0).astype(np.float32)


@dataclass
class MeasuredViews:
    """The measured depth of a sequence's frames (quarter size) with their cameras and poses."""
    views: list[tuple[np.ndarray, Intrinsics, np.ndarray]] = field(default_factory=list)
    every: int = 1      # a view kept every this many frames
    seen: int = 0

    def add(self, depth: np.ndarray, intrinsics: Intrinsics, world_to_camera: np.ndarray) -> None:
        """``depth`` metres (0 = none: only measured pixels) seen by a camera at ``world_to_camera``
        (4x4, the inverse of its pose)."""
        self.seen += 1
        if (self.seen - 1) % self.every:
            return
        # the cells' camera: each cell's centre on the frame's pixel-centre grid
        self.views.append((min_pool(depth), intrinsics.scaled(1.0 / STRIDE, "center"), world_to_camera))
        if len(self.views) > MAX_VIEWS:
            self.views = self.views[::2]
            self.every *= 2

    def seen_through(self, points: np.ndarray, tol: float) -> np.ndarray:
        """True for each world point (N,3) that some view measured a surface more than ``tol``
        metres behind: the camera saw through it, so it is empty space."""
        out = np.zeros(len(points), bool)
        if len(points) == 0:
            return out
        P = np.asarray(points, np.float64)
        for d, K, ext in self.views:
            Pc = P @ ext[:3, :3].T + ext[:3, 3]
            z = Pc[:, 2]
            front = z > 1e-3
            zs = np.where(front, z, 1.0)
            u = np.rint(K.fx * Pc[:, 0] / zs + K.cx).astype(np.int64)
            v = np.rint(K.fy * Pc[:, 1] / zs + K.cy).astype(np.int64)
            h, w = d.shape
            ok = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
            m = d[np.where(ok, v, 0), np.where(ok, u, 0)]
            out |= ok & (m > 0) & (m > z + tol)
        return out
