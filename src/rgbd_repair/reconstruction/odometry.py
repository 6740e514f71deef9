"""Open3D's RGB-D odometry between two frames."""

from __future__ import annotations

import cv2
import numpy as np

from ..core import extras
from ..core.geometry import Intrinsics


def _o3d_rgbd(o3d, rgb: np.ndarray, depth: np.ndarray, max_depth: float, intensity: bool):
    return o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(rgb, np.uint8)), o3d.geometry.Image(np.ascontiguousarray(depth, np.float32)),
        depth_scale=1.0, depth_trunc=max_depth, convert_rgb_to_intensity=intensity)


def _fit_rgb(rgb: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if rgb.shape[:2] == shape:
        return rgb

    return cv2.resize(rgb, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)


def rgbd_odometry(rgb: np.ndarray, depth: np.ndarray, rgb_prev: np.ndarray, depth_prev: np.ndarray,
                  intrinsics: Intrinsics, max_depth: float = 4.0, init: np.ndarray | None = None) -> np.ndarray | None:
    """Open3D's RGB-D odometry (hybrid photometric and geometric term) from the previous frame to
    this one: the 4x4 matrix that maps this camera's points into the previous camera's (so this
    frame's camera-to-world pose is ``pose_prev @ T``), or None where it does not converge.
    Colour uint8 at the depth's size, depth metres (0 = missing); ``init``: the starting guess of
    that matrix (default the identity; e.g. ``inv(pose_prev) @ pose`` from external poses, which
    the odometry then refines)."""
    o3d = extras.open3d()
    h, w = depth.shape
    intr = intrinsics
    if intr.width and intr.width != w:
        intr = intr.scaled(w / intr.width, "center")
    K = o3d.camera.PinholeCameraIntrinsic(w, h, intr.fx, intr.fy, intr.cx, intr.cy)
    cur = _o3d_rgbd(o3d, _fit_rgb(rgb, (h, w)), depth, max_depth, True)
    prev = _o3d_rgbd(o3d, _fit_rgb(rgb_prev, depth_prev.shape), depth_prev, max_depth, True)
    ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
        cur, prev, K, np.eye(4) if init is None else np.asarray(init, np.float64),
        o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
        o3d.pipelines.odometry.OdometryOption())
    return np.asarray(T) if ok else None
