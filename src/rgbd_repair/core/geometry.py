"""Camera intrinsics, back-projection to coloured point clouds, PLY files and Poisson meshes.

Back-projection is the pinhole model the camera SDKs and Open3D use: a pixel ``(u, v)`` with
depth ``z`` (metres along the optical axis, not along the ray) maps to
``X = (u - cx) z / fx, Y = (v - cy) z / fy, Z = z``.

Intrinsics after super-resolution by ``s`` depend on the pixel grid
(:mod:`rgbd_repair.core.sampling`): on the ``corner`` grid low-resolution pixel ``i`` sits at
output pixel ``i * s``, so ``fx, fy, cx, cy`` all multiply by ``s``; on the ``center`` grid it
sits at ``s * i + (s - 1) / 2``, so ``cx' = s * cx + (s - 1) / 2`` (the same for ``cy``)
(:meth:`Intrinsics.scaled`).
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from ..core import extras
from .cameras import CAMERAS
from .errors import RgbdError


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def scaled(self, s: float, grid: str = "corner") -> "Intrinsics":
        """Intrinsics of the same camera at ``s`` times the resolution on pixel grid ``grid``
        (see the module doc)."""
        off = (s - 1) / 2.0 if grid == "center" else 0.0
        return replace(self, fx=self.fx * s, fy=self.fy * s, cx=self.cx * s + off, cy=self.cy * s + off,
                       width=None if self.width is None else int(round(self.width * s)),
                       height=None if self.height is None else int(round(self.height * s)))

    @classmethod
    def from_K(cls, K: np.ndarray, width: int | None = None, height: int | None = None) -> "Intrinsics":
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise RgbdError(f"intrinsic matrix must be 3x3, got {K.shape}")
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height)


# Nominal intrinsics of the camera presets that have them (rgbd_repair.core.cameras).
INTRINSICS_PRESETS: dict[str, Intrinsics] = {name: Intrinsics(*cam.intrinsics) for name, cam in CAMERAS.items()
                                             if cam.intrinsics is not None}


def load_intrinsics(path: str | os.PathLike) -> Intrinsics:
    """Intrinsics from JSON: Open3D's format (``width``, ``height``, ``intrinsic_matrix`` as 9
    numbers, column-major as Open3D writes it) or ``{"fx", "fy", "cx", "cy"}``."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise RgbdError(f"{path}: no such intrinsics file") from None
    except (OSError, json.JSONDecodeError) as e:
        raise RgbdError(f"{path}: not a readable JSON file ({e})") from None
    if "intrinsic_matrix" in obj:
        m = np.asarray(obj["intrinsic_matrix"], dtype=np.float64)
        if m.size != 9:
            raise RgbdError(f"{path}: intrinsic_matrix must have 9 numbers, got {m.size}")
        K = m.reshape(3, 3).T if m.ndim == 1 else m  # Open3D stores it column-major
        return Intrinsics.from_K(K, obj.get("width"), obj.get("height"))
    try:
        return Intrinsics(float(obj["fx"]), float(obj["fy"]), float(obj["cx"]), float(obj["cy"]),
                          obj.get("width"), obj.get("height"))
    except KeyError as e:
        raise RgbdError(f"{path}: missing {e}; give Open3D's intrinsic_matrix or fx, fy, cx, cy") from None


def to_point_cloud(depth: np.ndarray, rgb: np.ndarray | None, K, as_open3d: bool = False):
    """One point per valid pixel (depth > 0): ``(points (N,3) float32 metres, colours (N,3) uint8)``.

    ``K`` is a 3x3 matrix or :class:`Intrinsics`. With ``as_open3d=True`` an
    ``open3d.geometry.PointCloud`` is returned instead (Open3D must be installed).
    """
    intr = K if isinstance(K, Intrinsics) else Intrinsics.from_K(K)
    if rgb is not None and rgb.shape[:2] != depth.shape:
        raise RgbdError(f"colour {rgb.shape[1]}x{rgb.shape[0]} and depth {depth.shape[1]}x{depth.shape[0]} differ in size")
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], 1).astype(np.float32)
    cols = rgb[v, u].astype(np.uint8) if rgb is not None else np.full((len(z), 3), 200, np.uint8)
    if not as_open3d:
        return pts, cols
    o3d = extras.open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    pc.colors = o3d.utility.Vector3dVector(cols.astype(np.float64) / 255.0)
    return pc


def _K_matrix(K, what: str) -> np.ndarray:
    if isinstance(K, Intrinsics):
        return K.K
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise RgbdError(f"{what} must be a 3x3 intrinsic matrix or Intrinsics, got shape {K.shape}")
    return K


def _pose_matrix(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise RgbdError(f"{what} must be a finite 4x4 camera-to-world matrix, got shape {T.shape}")
    return T


def reproject_depth(depth_src: np.ndarray, K_src, T_src_to_world: np.ndarray, K_dst, T_dst_to_world: np.ndarray,
                    shape_dst: tuple[int, int], values: np.ndarray | None = None):
    """Forward-warp a depth map (metres, 0 = missing) from one camera into another.

    Every valid source pixel is back-projected (the module's pinhole model), moved by
    ``inv(T_dst_to_world) @ T_src_to_world`` (poses are 4x4 camera-to-world matrices, metres)
    and projected into the destination camera (``K_dst``: a 3x3 matrix or :class:`Intrinsics`)
    at the nearest pixel of a ``shape_dst`` (h, w) image. Where several points land on one
    pixel the nearest surface wins (a z-buffer). The result is float32 depth along the
    destination camera's optical axis, 0 where no point landed (outside the source's view,
    occluded in it, or a crack between splatted points where the destination sees the surface
    larger than the source did).

    ``values`` (H x W, the source's size, float32): a value carried with each point (the
    winner's at each destination pixel, 0 where none landed); the result is then ``(depth,
    carried)``; of points at equal depth on one pixel, one wins. Float32 over every source pixel, no
    masked copies: a source pixel's ray is separable (a term of its column plus one of its row),
    the projection is NumPy's, the z-buffer PyTorch's scatter-max of inverse depth
    (``torch.Tensor.scatter_reduce``); with ``values`` the maximum is taken over int64 keys, inverse
    depth's bits above the value's, so the one scatter carries the value (2 ms more than depth
    alone at 640x480, where looking the winner up by its index cost 7 ms more and a second pass
    30 ms)."""

    depth_src = np.asarray(depth_src, np.float32)
    if depth_src.ndim != 2:
        raise RgbdError(f"depth_src must be a 2-D depth map (H x W metres), got shape {depth_src.shape}")
    if values is not None:
        values = np.ascontiguousarray(values, np.float32)
        if values.shape != depth_src.shape:
            raise RgbdError(f"values must be one float per source pixel, the source depth's size {depth_src.shape}, "
                            f"got {values.shape}")
    h, w = (int(x) for x in shape_dst[:2])
    if h <= 0 or w <= 0:
        raise RgbdError(f"shape_dst must be a positive (height, width), got {tuple(shape_dst)}")
    Ks, Kd = _K_matrix(K_src, "K_src"), _K_matrix(K_dst, "K_dst")
    T = np.linalg.inv(_pose_matrix(T_dst_to_world, "T_dst_to_world")) @ _pose_matrix(T_src_to_world, "T_src_to_world")
    # Homogeneous destination pixel of source pixel (u, v) at depth z: z * (Kd R) ray(u, v) + Kd t,
    # ray = ((u - cx) / fx, (v - cy) / fy, 1); its third row is the destination depth (Kd's last row is 0 0 1).
    A, b = Kd @ T[:3, :3], Kd @ T[:3, 3]
    hs, ws = depth_src.shape
    xn, yn = (np.arange(ws) - Ks[0, 2]) / Ks[0, 0], (np.arange(hs) - Ks[1, 2]) / Ks[1, 1]

    def row(i: int) -> np.ndarray:  # row i of the homogeneous destination pixel, every source pixel
        q = (A[i, 0] * xn).astype(np.float32)[None, :] + (A[i, 1] * yn + A[i, 2]).astype(np.float32)[:, None]
        q *= depth_src
        q += np.float32(b[i])
        return q

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        zd = row(2)
        r = np.float32(1.0) / zd
        ud, vd = row(0), row(1)
        for q in (ud, vd):  # the nearest pixel, half to even (NaN and inf fail the bounds below)
            q *= r
            np.rint(q, out=q)
        inside = (depth_src > 0) & (zd > 0) & (ud >= 0) & (ud < w) & (vd >= 0) & (vd < h)
        if h * w >= 2 ** 24:  # the linear index beyond float32's exact integers
            vd = vd.astype(np.float64)
        vd *= w
        vd += ud
    lin = torch.from_numpy(vd.reshape(-1)).to(torch.int64).masked_fill_(torch.from_numpy(~inside.reshape(-1)), h * w)  # h*w: the misses' bin
    if values is None:
        # the z-buffer on inverse depth: the nearest surface has the largest, a pixel no point reached keeps 0
        zbuf = torch.zeros(h * w + 1).scatter_reduce_(0, lin, torch.from_numpy(r.reshape(-1)), "amax")
        near = zbuf[: h * w].numpy().reshape(h, w)
    else:
        # the same z-buffer on int64 keys: inverse depth's float32 bits (positive floats order as their
        # bits) in the high word, the value's in the low, so that the maximum carries the nearest
        # point's value with it; the words are written and read in place (no shifts)
        lo, hi = (0, 1) if sys.byteorder == "little" else (1, 0)
        words = np.empty((hs * ws, 2), np.float32)
        words[:, hi], words[:, lo] = r.reshape(-1), values.reshape(-1)
        zbuf = torch.zeros(h * w + 1, dtype=torch.int64).scatter_reduce_(0, lin, torch.from_numpy(words.view(np.int64)[:, 0]), "amax")
        zk = zbuf[: h * w].numpy().view(np.float32).reshape(h * w, 2)
        near = np.ascontiguousarray(zk[:, hi]).reshape(h, w)
    # depth = 1 / near; OpenCV gives inf where near is 0, and THRESH_TOZERO_INV turns inf to 0
    out = cv2.threshold(cv2.divide(1.0, near), float(np.finfo(np.float32).max), 0, cv2.THRESH_TOZERO_INV)[1]
    if values is None:
        return out
    return out, np.ascontiguousarray(zk[:, lo]).reshape(h, w)  # 0 where no point landed
