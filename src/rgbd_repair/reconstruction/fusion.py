"""Fusion: a sequence of RGB-D frames integrated into Open3D's ScalableTSDFVolume, with the poses
the sequence carries (TUM's groundtruth.txt, 7-Scenes' pose files) or, where it has none, Open3D's
RGB-D odometry frame to frame; the mesh (marching cubes) and a point cloud come out.

:func:`surface_distances` scores a fused surface against a reference one: completeness (the
fraction of reference points within a distance of the fused surface) and accuracy (the reverse
distance, to the reference's triangles), as ``benchmarks/fusion_quality.py`` reports them.

Poses are 4x4 camera-to-world matrices (metres); Open3D's integration takes the inverse.
"""

from __future__ import annotations

import functools
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import cv2
import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ..core import extras
from ..core.errors import RgbdError
from ..io.recordings.frame import RecordedFrame
from .freespace import MeasuredViews
from .odometry import _fit_rgb, _o3d_rgbd, rgbd_odometry


TRUNC_VOXELS = 4      # the TSDF's truncation, in voxels
GAP_VOXELS = 2        # a fill surface within this many voxels of the measured one is that surface
FILL_VOXELS = 2       # the fills' volume is this many times coarser (a quarter of the memory a square metre;
                      # fills are centimetres off in any case)


@dataclass
class FusionResult:
    mesh: object                       # open3d.geometry.TriangleMesh
    cloud: object                      # open3d.geometry.PointCloud
    poses: list[np.ndarray] = field(default_factory=list)
    frames: int = 0
    odometry: bool = False             # poses tracked with Open3D's RGB-D odometry
    lost: int = 0                      # frames odometry could not register (integrated at the last pose)
    volume: str = "ScalableTSDFVolume"
    fills: str = "apart"               # how fills were fused: "apart" (never carving measured surface) or "together"
    fill_points: int = 0               # fill-surface points kept beside the measured surface ("apart")
    fill_points_dropped: int = 0       # ... left out: on the measured surface, or where a camera saw through them


def fuse_frames(frames: Iterable[RecordedFrame], voxel: float = 0.01, max_depth: float = 4.0,
                depth_fn: Callable[[RecordedFrame], np.ndarray] | None = None, odometry: bool | None = None,
                on_frame: Callable[[RecordedFrame, np.ndarray, np.ndarray], None] | None = None,
                limit: int | None = None, progress: bool = False, total: int | None = None,
                fills: str = "apart") -> FusionResult:
    """Integrate ``frames`` into a ScalableTSDFVolume (``voxel`` metres, truncation 4 voxels).

    ``depth_fn(frame)`` gives the depth to integrate (default: the frame's own), e.g. a repaired
    one: its pixels that differ from the frame's measured depth are fills. ``fills="apart"`` (the
    default) fuses the measured pixels alone into one volume, exactly as the raw frames would be,
    and the fills alone into a second at twice the voxel; the map is the measured surface plus the
    second's surface where it is neither on the measured one (within 2 voxels) nor in space a
    camera measured empty (seen through, more than the truncation in front of a measured
    surface): a wrong fill never erases or bends what the cameras measured, and the map is at
    least as complete as the raw frames'. ``fills="together"`` integrates the repaired frames
    into one volume (a fill averaged with the measurements where they meet).

    ``odometry`` None tracks with Open3D's RGB-D odometry only when a frame has no pose, True
    always (the first pose: the frame's own or the identity), on the repaired depth. ``on_frame
    (frame, depth, pose)`` is called after each integration (the Rerun log); ``progress``: a
    bar, with ``total`` frames where the caller knows them."""
    if fills not in ("apart", "together"):
        raise RgbdError(f"fills={fills!r}: choose 'apart' or 'together'")
    o3d = extras.open3d()
    hashed = _scalable_integrates(o3d)
    measured_vol, fill_vol = _volume(o3d, voxel), None
    views = MeasuredViews()
    res = FusionResult(None, None, fills=fills)
    bar = tqdm(total=total, unit="frame", desc="fuse", disable=not progress)
    prev, pose_prev = None, None
    kept: list[tuple] = []  # the frames, only where the hashed volume does not integrate (the uniform fallback)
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
        ext = np.linalg.inv(pose)
        measured = depth
        if fills == "apart" and depth is not f.depth:
            measured = _measured_only(depth, f.depth)
            views.add(np.where(measured < max_depth, measured, 0.0), intr, ext)
            if fill_vol is None and (measured != depth).any():
                fill_vol = _volume(o3d, FILL_VOXELS * voxel)
        images = [(measured_vol, _o3d_rgbd(o3d, rgb, measured, max_depth, False))]
        if fill_vol is not None:  # the fills alone: the measured surface is the other volume's
            images.append((fill_vol, _o3d_rgbd(o3d, rgb, np.where(measured > 0, 0.0, depth).astype(np.float32),
                                               max_depth, False)))
        for vol, rgbd in images:
            vol.integrate(rgbd, K, ext)
        if not hashed:
            kept.append(([rgbd for _, rgbd in images], K, ext, depth[::8, ::8].copy(), intr, pose))
        res.poses.append(np.asarray(pose))
        res.frames += 1
        if on_frame is not None:
            on_frame(f, depth, pose)
        bar.update(1)
    bar.close()
    if res.frames == 0:
        raise RgbdError("no frames to fuse")
    if not hashed:
        print(f"note: Open3D {o3d.__version__}'s ScalableTSDFVolume integrates nothing here; fusing into a bounded "
              "UniformTSDFVolume instead (coarser past 5 m, more memory); pip install 'open3d>=0.19,<0.20' fixes it",
              file=sys.stderr)
        measured_vol, fill_vol = (_uniform_volume(o3d, kept, voxel, max_depth, i) if vol is not None else None
                                  for i, vol in enumerate((measured_vol, fill_vol)))
        res.volume = "UniformTSDFVolume"
    res.cloud, res.mesh = measured_vol.extract_point_cloud(), measured_vol.extract_triangle_mesh()
    if fill_vol is not None:
        _add_fill_surface(res, fill_vol, views, voxel)
    res.mesh.compute_vertex_normals()
    return res


def _volume(o3d, voxel: float):
    return o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel, sdf_trunc=TRUNC_VOXELS * voxel,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8)


def _measured_only(depth: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """``depth`` where it is the frame's measured depth (within 1 mm), 0 at its fills."""
    if raw.shape != depth.shape:
        raw = cv2.resize(raw, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_NEAREST)
    same = (raw > 0) & (np.abs(depth - raw) <= 1e-3)
    return np.where(same, depth, 0.0).astype(np.float32)


def _add_fill_surface(res: FusionResult, fill_vol, views: MeasuredViews, voxel: float) -> None:
    """The repaired volume's surface where it adds to the measured one (see :func:`fuse_frames`)."""
    # a copy: the tree keeps the array it is given, and the mesh's buffer moves when fills are added
    ref = np.array(res.mesh.vertices if len(res.mesh.vertices) else res.cloud.points, np.float64)
    tree = cKDTree(ref) if len(ref) else None

    def keep(points: np.ndarray) -> np.ndarray:
        far = np.ones(len(points), bool) if tree is None else \
            tree.query(points, distance_upper_bound=GAP_VOXELS * voxel, workers=-1)[0] > GAP_VOXELS * voxel
        far[far] = ~views.seen_through(points[far], TRUNC_VOXELS * voxel)
        return far

    mesh = fill_vol.extract_triangle_mesh()
    k = keep(np.asarray(mesh.vertices))
    mesh.remove_vertices_by_mask(~k)
    res.mesh += mesh
    cloud = fill_vol.extract_point_cloud()
    k = keep(np.asarray(cloud.points))
    res.fill_points, res.fill_points_dropped = int(k.sum()), int((~k).sum())
    res.cloud += cloud.select_by_index(np.nonzero(k)[0].tolist())


@functools.lru_cache(maxsize=None)
def _scalable_integrates(o3d) -> bool:
    """Whether the installed Open3D's ScalableTSDFVolume integrates: a flat wall 1.5 m away gives
    points (Open3D 0.20's wheels here give none, 0.19's do)."""
    vol = _volume(o3d, 0.02)
    depth = np.full((48, 64), 1.5, np.float32)
    rgbd = _o3d_rgbd(o3d, np.full((48, 64, 3), 128, np.uint8), depth, 4.0, False)
    vol.integrate(rgbd, o3d.camera.PinholeCameraIntrinsic(64, 48, 50.0, 50.0, 31.5, 23.5), np.eye(4))
    return len(vol.extract_point_cloud().points) > 0


def _uniform_volume(o3d, kept, voxel: float, max_depth: float, which: int = 0, max_side: int = 512):
    """A UniformTSDFVolume over the frames' bounding box (at most ``max_side`` voxels a side),
    integrating the ``which``-th image of each kept frame."""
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
        length=side, resolution=res, sdf_trunc=TRUNC_VOXELS * max(voxel, side / res),
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=lo.reshape(3, 1))
    for images, K, ext, *_ in kept:
        if which < len(images):
            vol.integrate(images[which], K, ext)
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


def surface_distances(reference, fused, within: float = 0.02) -> dict:
    """Completeness: the fraction of ``reference``'s points within ``within`` metres of the
    ``fused`` surface; accuracy: the mean and median distance of the fused points to the
    reference surface, and the fraction within ``within`` (precision). Each is an Open3D
    TriangleMesh (its vertices the points, distances to its triangles, Open3D's RaycastingScene)
    or an (N,3) array of points (distances to the nearest point)."""
    ref_pts, fus_pts = _points(reference), _points(fused)
    if len(fus_pts) == 0:
        return {"completeness": 0.0, "accuracy_mean_m": float("nan"), "accuracy_median_m": float("nan"),
                "precision": 0.0}
    d_ref, d_fus = _distance_to(fused, ref_pts), _distance_to(reference, fus_pts)
    return {"completeness": float(np.mean(d_ref <= within)), "accuracy_mean_m": float(np.mean(d_fus)),
            "accuracy_median_m": float(np.median(d_fus)), "precision": float(np.mean(d_fus <= within))}


def _points(surface) -> np.ndarray:
    return np.asarray(surface.vertices if hasattr(surface, "vertices") else surface, np.float64).reshape(-1, 3)


def _distance_to(surface, points: np.ndarray) -> np.ndarray:
    """The distance of each point to ``surface``: its triangles where it is a mesh that has
    some, else its points."""
    if hasattr(surface, "triangles") and len(surface.triangles):
        o3d = extras.open3d()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(surface))
        return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(np.float64)
    return cKDTree(_points(surface)).query(points, workers=-1)[0]
