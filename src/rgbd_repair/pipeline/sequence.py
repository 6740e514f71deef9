"""A recording or sequence repaired frame by frame and written back."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..core import extras
from ..core.errors import RgbdError
from ..io.depth import get_format
from ..io.recordings.bags import _bag_events
from ..io.recordings.folders import _folder_defaults
from ..io.recordings.frame import PAIR_MIN_DT, RecordedFrame
from ..io.recordings.open import Recording
from ..io.recordings.realsense import RealSenseWriter
from ..io.recordings.writers import _BagOutput, _FolderOutput, _out_is_folder
from ..reconstruction.fusion import FusionResult, fuse_frames, write_mesh
from ..viz.rerun import RerunLog
from .repairer import Repairer
from .temporal import TemporalRepairer


def _bar_total(rec: Recording, progress: bool, limit: int | None) -> int | None:
    """The frames a progress bar over ``rec`` counts to (None: not known, or no bar)."""
    total = rec.frame_count() if progress else None
    return min(total, limit) if total and limit else total


def repair_recording(rec: Recording, out: str | os.PathLike, repairer, scale: int = 1, grid: str = "center",
                     keep_measured: bool = True, rerun: str | os.PathLike | None = None, progress: bool = False,
                     limit: int | None = None, temporal: bool | None = None, refine_poses: bool = False) -> dict:
    """Repair every frame of ``rec`` and write the result: a folder of 16-bit PNGs when ``out``
    ends in ``/``; else a bag of the input's kind (ROS 1 .bag; ROS 2 bag folder, .db3 or .mcap) with
    every message copied and the repaired depth on ``<depth topic>_repaired``, or for a RealSense
    recording a RealSense .db3 of the colour and the repaired (aligned) depth. Frames written
    before a fault in the input stay written (the bag is closed with them); the fault is then
    raised as :class:`RgbdError`. ``temporal``: the frames' fills are smoothed toward the
    previous output re-projected with the poses (:class:`rgbd_repair.pipeline.temporal.TemporalRepairer`;
    Open3D odometry where the recording has none; ``refine_poses``: the given poses' motion refined
    by that odometry); None (the default): so wherever :func:`temporal_possible`, False: each frame
    alone. Returns a summary dict."""
    out_s = str(out)
    seq = None
    _check_refine_poses(refine_poses, temporal is not False)
    if temporal:
        seq = TemporalRepairer(repairer, refine_pose=refine_poses)
    out = Path(out_s)
    if out.resolve() == rec.path.resolve():
        raise RgbdError(f"{out}: is the input; refusing to overwrite it, choose another --out")
    folder = _out_is_folder(out_s)
    if rec.kind in ("tum", "7scenes") and not folder:
        raise RgbdError(f"{out}: a folder sequence is written as a folder of PNGs; end --out with /")
    log = RerunLog(rerun) if rerun else None
    writer = None
    n = 0
    bar = tqdm(total=_bar_total(rec, progress, limit), unit="frame", desc=f"repair {rec.kind}",
               disable=not progress)
    events = None
    try:
        if folder:
            fmt = rec.depth_format
            if rec.kind in ("tum", "7scenes"):
                fmt = _folder_defaults(rec, rec.kind)[0]
            writer = _FolderOutput(out, fmt or "uint16_mm", grid)
            source = ((("frame", f) for f in rec.frames()))
        elif rec.kind == "realsense":
            source = (("frame", f) for f in rec.frames())
        else:
            events = _bag_events(rec, copy=True)
            meta = next(events)[1]
            writer = _BagOutput(out, rec.storage, meta, rec, scale, grid, confidence=bool(repairer.confidence))
            source = events
        for ev in source:
            if ev[0] == "raw":
                writer.copy(*ev[1:])
                continue
            if ev[0] != "frame":
                continue
            f = ev[1]
            if folder and rec.kind == "realsense" and n == 0 and abs(rec.units - 0.001) > 1e-9:

                writer.fmt = get_format(f"uint16_scale{1.0 / rec.units:g}")
            if scale == 1 and f.rgb.shape[:2] != f.depth.shape:
                raise RgbdError(f"{rec.path}: depth is {f.depth.shape[1]}x{f.depth.shape[0]} but colour "
                                f"{f.rgb.shape[1]}x{f.rgb.shape[0]}; record the depth registered to the colour "
                                "(e.g. aligned_depth_to_color) or give --scale when the colour is larger")
            if temporal is None and n == 0 and temporal_possible(f):
                seq = TemporalRepairer(repairer, refine_pose=refine_poses)
            try:
                if seq is not None:
                    res = seq.repair(f.rgb, f.depth, f.intrinsics, f.pose, keep_measured=keep_measured, scale=scale,
                                     grid=grid)
                else:
                    res = repairer.repair(f.rgb, f.depth, scale=scale, keep_measured=keep_measured, grid=grid)
            except RgbdError as e:
                raise RgbdError(f"{rec.path}: frame {f.index} ({f.timestamp:.6f}): {e}") from None
            if writer is None:  # RealSense output: set up with the first frame's size
                intr = f.intrinsics if scale == 1 else f.intrinsics.scaled(scale, grid)
                writer = RealSenseWriter(out, intr, rec.units, colour_shape=res.rgb.shape[:2],
                                         depth_shape=res.depth.shape)
            est = np.ones(res.depth.shape, bool) if res.measured is None else ~res.measured
            if isinstance(writer, RealSenseWriter):
                writer.write(res.rgb, res.depth, f.timestamp, est)
            else:
                writer.write(f, res)
            if log is not None:
                intr = None if f.intrinsics is None or scale == 1 else f.intrinsics.scaled(scale, grid)
                log.log(f, f.depth if scale == 1 else None, res.depth, res.filled, res.rgb if scale > 1 else None, intr,
                        res.error)
            n += 1
            bar.update(1)
            if limit is not None and n >= limit:
                break
    except KeyboardInterrupt:  # stopped by the user: nothing partial
        if writer is not None:
            writer.abort()
            writer = None
        raise
    except RgbdError as e:
        if writer is not None:
            writer.close()
            writer = None
        if n:
            raise RgbdError(f"{e}; the {n} frames before it were written to {out}") from None
        raise
    finally:
        if events is not None:
            events.close()
        if writer is not None:
            writer.close()
        if log is not None:
            log.close()
        bar.close()
    if n == 0:
        raise RgbdError(f"{rec.path}: no frame with both depth and colour (paired within "
                        f"{PAIR_MIN_DT * 1000:.0f} ms); check the topics (--depth-topic, --rgb-topic)")
    return {"frames": n, "skipped": rec.skipped, "out": str(out), "kind": rec.kind, "backend": rec.backend,
            "temporal": None if seq is None else dict(seq.stats)}


def _check_refine_poses(refine_poses: bool, temporal: bool) -> None:
    if refine_poses and not temporal:
        raise RgbdError("--refine-poses refines the poses --temporal warps with; drop --no-temporal")


def temporal_possible(frame: RecordedFrame) -> bool:
    """Whether a sequence whose first frame is ``frame`` can be repaired with its history (the
    default): it has the camera's intrinsics, and poses or Open3D for the odometry."""
    return frame.intrinsics is not None and (frame.pose is not None or extras.available("open3d"))


def fuse_recording(rec: Recording, out: str | os.PathLike, repairer: Repairer | None = None,
                   temporal: bool | None = None, refine_poses: bool = False, voxel: float = 0.01,
                   max_depth: float = 4.0, odometry: bool = False, limit: int | None = None,
                   rerun: str | os.PathLike | None = None, progress: bool = False,
                   fills: str = "apart") -> tuple[FusionResult, Path, Path]:
    """Fuse ``rec`` into a TSDF volume (:func:`rgbd_repair.reconstruction.fuse_frames`, ``fills``
    apart from the measurements by default), each frame repaired first by ``repairer`` (None: the
    raw depth) through a :class:`TemporalRepairer` unless ``temporal`` is False (None, the
    default: with its history, as fusion has the intrinsics and Open3D it needs), and write the
    mesh to ``out`` and the point cloud beside it
    (``*_cloud.ply``); ``odometry``: track the camera with Open3D's RGB-D odometry even where the
    recording has poses; ``rerun``: also log every frame and the mesh. Returns the fusion's result
    and the two paths."""
    extras.open3d()  # say how to install Open3D before reading anything
    out = Path(out)
    if out.suffix.lower() != ".ply":
        raise RgbdError(f"{out}: the mesh is written as PLY; name the output *.ply")
    rep = repairer
    temporal = temporal is not False and rep is not None
    _check_refine_poses(refine_poses, temporal)
    if temporal:
        rep = TemporalRepairer(rep, refine_pose=refine_poses)
    log = RerunLog(rerun) if rerun else None
    repaired: dict[int, tuple] = {}

    def depth_fn(f):
        if rep is None:
            return f.depth
        r = rep.repair(f.rgb, f.depth, f.intrinsics, f.pose) if temporal else rep.repair(f.rgb, f.depth)
        repaired[f.index] = r.filled
        return r.depth

    def on_frame(f, depth, pose):
        if log is not None:
            log.log(replace(f, pose=pose), f.depth, depth, repaired.pop(f.index, None))

    try:
        res = fuse_frames(rec, voxel=voxel, max_depth=max_depth, depth_fn=depth_fn,
                          odometry=True if odometry else None, on_frame=on_frame, limit=limit, progress=progress,
                          total=_bar_total(rec, progress, limit), fills=fills)
        mesh, cloud = write_mesh(out, res)
        if log is not None:
            log.log_mesh(np.asarray(res.mesh.vertices, np.float32), np.asarray(res.mesh.triangles, np.uint32),
                         (np.asarray(res.mesh.vertex_colors) * 255).astype(np.uint8) if res.mesh.has_vertex_colors() else None)
    finally:
        if log is not None:
            log.close()
    return res, mesh, cloud
