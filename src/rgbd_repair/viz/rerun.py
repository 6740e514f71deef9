"""Colour, raw and repaired depth, confidence and the camera logged to a Rerun recording."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.errors import RgbdError
from ..core.extras import require
from ..core.geometry import Intrinsics
from ..io.recordings.frame import RecordedFrame


class RerunLog:
    """``--rerun FILE.rrd``: each frame's colour, raw and repaired depth, the filled pixels (0
    measured, 1 estimated), the expected error of each fill where the repair has a confidence
    (``error``, metres) and the camera (pinhole and, where known,
    its pose in the world) into an .rrd file for the Rerun viewer (``rerun FILE.rrd``)."""

    def __init__(self, path: str | os.PathLike, name: str = "rgbd-repair"):
        rr = self.rr = require("rerun")
        self.path = Path(path)
        if self.path.suffix != ".rrd":
            raise RgbdError(f"{self.path}: Rerun recordings end in .rrd; name the file *.rrd")
        if not self.path.parent.is_dir():
            raise RgbdError(f"{self.path}: the folder {self.path.parent} does not exist; create it first")
        self.stream = rr.RecordingStream(name)
        self.stream.save(str(self.path))
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)

    def log(self, frame: RecordedFrame, depth_raw: np.ndarray | None = None, depth_out: np.ndarray | None = None,
            filled: np.ndarray | None = None, rgb: np.ndarray | None = None, intrinsics: Intrinsics | None = None,
            error: np.ndarray | None = None) -> None:
        rr, s = self.rr, self.stream
        s.set_time("frame", sequence=int(frame.index))
        s.set_time("time", duration=float(frame.timestamp))
        cam = "world/camera"
        if frame.pose is not None:
            s.log(cam, rr.Transform3D(translation=frame.pose[:3, 3], mat3x3=frame.pose[:3, :3]))
        rgb = frame.rgb if rgb is None else rgb
        intr = intrinsics or frame.intrinsics
        if intr is not None:
            h, w = (depth_out if depth_out is not None else frame.depth).shape
            s.log(f"{cam}/image", rr.Pinhole(focal_length=[intr.fx, intr.fy], principal_point=[intr.cx, intr.cy],
                                             width=w, height=h))
        s.log(f"{cam}/image/rgb", rr.Image(rgb))
        s.log(f"{cam}/raw_depth", rr.DepthImage(frame.depth if depth_raw is None else depth_raw, meter=1.0))
        if depth_out is not None:
            s.log(f"{cam}/image/depth", rr.DepthImage(depth_out, meter=1.0))
        if filled is not None:
            s.log(f"{cam}/filled", rr.SegmentationImage(filled.astype(np.uint8)))
        if error is not None:  # the expected absolute error of each fill, metres
            s.log(f"{cam}/error", rr.DepthImage(error, meter=1.0))

    def log_mesh(self, vertices: np.ndarray, triangles: np.ndarray, colours: np.ndarray | None = None) -> None:
        self.stream.log("world/mesh", self.rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles,
                                                     vertex_colors=colours), static=True)

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
