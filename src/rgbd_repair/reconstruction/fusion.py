"""Fusion: a sequence of RGB-D frames integrated into Open3D's ScalableTSDFVolume, with the poses
the sequence carries (TUM's groundtruth.txt, 7-Scenes' pose files) or, where it has none, Open3D's
RGB-D odometry frame to frame; the mesh (marching cubes) and a point cloud come out.

:func:`surface_distances` scores a fused surface against a reference one: completeness (the
fraction of reference points within a distance of the fused surface) and accuracy (the reverse
distance), as ``benchmarks/fusion_quality.py`` reports them.

Poses are 4x4 camera-to-world matrices (metres); Open3D's integration takes the inverse.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ..core import extras
from ..core.errors import RgbdError
from ..io.recordings.frame import RecordedFrame
from .odometry import _fit_rgb, _o3d_rgbd, rgbd_odometry


@dataclass
class FusionResult:
    mesh: object                       # open3d.geometry.TriangleMesh
    cloud: object                      # open3d.geometry.PointCloud
    poses: list[np.ndarray] = field(default_factory=list)
    frames: int = 0
    odometry: bool = False             # poses tracked with Open3D's RGB-D odometry
    lost: int = 0                      # frames odometry could not register (integrated at the last pose)
    volume: str = "ScalableTSDFVolume"


def fuse_frames(frames: Iterable[RecordedFrame], voxel: float = 0.01, max_depth: float = 4.0,
                depth_fn: Callable[[RecordedFrame], np.ndarray] | None = None, odometry: bool | None = None,
                on_frame: Callable[[RecordedFrame, np.ndarray, np.ndarray], None] | None = None,
                limit: int | None = None, progress: bool = False, total: int | None = None) -> FusionResult:
    """Integrate ``frames`` into a ScalableTSDFVolume (``voxel`` metres, truncation 4 voxels).

    ``depth_fn(frame)`` gives the depth to integrate (default: the frame's own, e.g. a repaired
    one); ``odometry`` None tracks with Open3D's RGB-D odometry only when a frame has no pose,
    True always (the first pose: the frame's own or the identity). ``on_frame(frame, depth,
    pose)`` is called after each integration (the Rerun log); ``progress``: a bar, with ``total``
    frames where the caller knows them."""
    o3d = extras.open3d()
    vol = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel, sdf_trunc=4 * voxel, color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8)
    res = FusionResult(None, None)
    bar = tqdm(total=total, unit="frame", desc="fuse", disable=not progress)
    prev, pose_prev = None, None
    kept = []
    for f in frames:
        if limit is not None and res.frames >= limit:
            break
        if f.intrinsics is None:
            raise RgbdError("fusion needs the camera intrinsics: the recording has no CameraInfo; give --camera NAME")
        depth = f.depth if depth_fn is None else depth_fn(f)
        h, w = depth.shape
        intr = f.intrinsics
        if intr.width and intr.width != w:
            intr = intr.scaled(w / intr.width, "center")
        rgb = _fit_rgb(f.rgb, (h, w))
        K = o3d.camera.PinholeCameraIntrinsic(w, h, intr.fx, intr.fy, intr.cx, intr.cy)
        track = odometry if odometry is not None else f.pose is None
        if track:
            res.odometry = True
            if prev is None:
                pose = f.pose if f.pose is not None else np.eye(4)
            else:
                T = rgbd_odometry(rgb, depth, *prev, intr, max_depth)
                if T is None:
                    res.lost += 1
                    T = np.eye(4)
                pose = pose_prev @ T  # T maps the current camera's points into the previous camera's
            prev = (rgb, depth)
        else:
            pose = f.pose
        pose_prev = pose
        rgbd = _o3d_rgbd(o3d, rgb, depth, max_depth, False)
        vol.integrate(rgbd, K, np.linalg.inv(pose))
        kept.append((rgbd, K, np.linalg.inv(pose), depth[::8, ::8].copy(), intr, pose))
        res.poses.append(np.asarray(pose))
        res.frames += 1
        if on_frame is not None:
            on_frame(f, depth, pose)
        bar.update(1)
    bar.close()
    if res.frames == 0:
        raise RgbdError("no frames to fuse")
    res.cloud = vol.extract_point_cloud()
    if len(res.cloud.points) == 0:  # some Open3D builds (0.20 wheels here) integrate nothing into the hashed volume
        print(f"note: Open3D {o3d.__version__}'s ScalableTSDFVolume integrated nothing; fusing into a bounded "
              "UniformTSDFVolume instead (coarser past 5 m, more memory); pip install 'open3d>=0.19,<0.20' fixes it",
              file=sys.stderr)
        vol = _uniform_volume(o3d, kept, voxel, max_depth)
        res.cloud = vol.extract_point_cloud()
        res.volume = "UniformTSDFVolume"
    res.mesh = vol.extract_triangle_mesh()
    res.mesh.compute_vertex_normals()
    return res


def _uniform_volume(o3d, kept, voxel: float, max_depth: float, max_side: int = 512):
    """A UniformTSDFVolume over the frames' bounding box (at most ``max_side`` voxels a side)."""
    pts = []
    for _, _, _, d, intr, pose in kept:
        v, u = np.nonzero((d > 0) & (d < max_depth))
        z = d[v, u].astype(np.float64)
        P = np.stack([(u * 8 - intr.cx) * z / intr.fx, (v * 8 - intr.cy) * z / intr.fy, z], 1)
        pts.append(P @ pose[:3, :3].T + pose[:3, 3])
    P = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(P) == 0:
        raise RgbdError(f"no depth pixel nearer than --max-depth {max_depth:g} m to fuse; check the depth format "
                        "(--camera, --depth-format) or raise --max-depth")
    lo, hi = P.min(0) - 8 * voxel, P.max(0) + 8 * voxel
    side = float((hi - lo).max())
    res = int(min(max_side, np.ceil(side / voxel)))
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length=side, resolution=res, sdf_trunc=4 * max(voxel, side / res),
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=lo.reshape(3, 1))
    for rgbd, K, ext, *_ in kept:
        vol.integrate(rgbd, K, ext)
    return vol


def write_mesh(path: str | os.PathLike, res: FusionResult) -> tuple[Path, Path]:
    """The mesh at ``path`` (PLY) and the point cloud beside it (``*_cloud.ply``), each atomically."""
    o3d = extras.open3d()
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise RgbdError(f"{path}: the mesh is written as PLY; name the output *.ply")
    if not path.parent.is_dir():
        raise RgbdError(f"{path}: the output folder {path.parent} does not exist; create it first")
    cloud = path.with_name(f"{path.stem}_cloud.ply")
    for target, write in ((path, lambda p: o3d.io.write_triangle_mesh(str(p), res.mesh)),
                          (cloud, lambda p: o3d.io.write_point_cloud(str(p), res.cloud))):
        tmp = target.with_name(f".{target.stem}.tmp.ply")
        if not write(tmp):
            raise RgbdError(f"{target}: Open3D could not write it; check the folder is writable")
        os.replace(tmp, target)
    return path, cloud


def surface_distances(reference: np.ndarray, fused: np.ndarray, within: float = 0.02) -> dict:
    """Completeness: the fraction of ``reference`` points (N,3) within ``within`` metres of a
    ``fused`` point; accuracy: the mean and median distance of the fused points to the reference,
    and the fraction of them within ``within`` (precision)."""

    if len(fused) == 0:
        return {"completeness": 0.0, "accuracy_mean_m": float("nan"), "accuracy_median_m": float("nan"),
                "precision": 0.0}
    d_ref, _ = cKDTree(fused).query(reference, distance_upper_bound=10 * within, workers=-1)
    d_fus, _ = cKDTree(reference).query(fused, workers=-1)
    return {"completeness": float(np.mean(d_ref <= within)), "accuracy_mean_m": float(np.mean(d_fus)),
            "accuracy_median_m": float(np.median(d_fus)), "precision": float(np.mean(d_fus <= within))}
