"""A recorded frame, the recording's encodings, and the helpers every reader shares."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...core.errors import RgbdError
from ...core.geometry import Intrinsics

PAIR_MIN_DT = 0.020   # colour paired with depth within max(this, half a frame period)


DEPTH_ENCODINGS = {"16UC1": "mm", "mono16": "mm", "32FC1": "m"}


COLOUR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}


RS_DEPTH_UNITS = 0.001


@dataclass
class RecordedFrame:
    """One frame of a sequence: ``rgb`` uint8 HxWx3, ``depth`` float32 metres (0 = missing),
    ``timestamp`` seconds, ``intrinsics`` of the depth (registered to the colour), ``pose`` the
    4x4 camera-to-world matrix or None, ``index`` its place in the sequence, ``name`` a file stem."""

    rgb: np.ndarray
    depth: np.ndarray
    timestamp: float
    intrinsics: Intrinsics
    pose: np.ndarray | None = None
    index: int = 0
    name: str = ""
    meta: dict = field(default_factory=dict, repr=False)


def _fit_intrinsics(intr: Intrinsics, shape: tuple[int, int], where: object) -> Intrinsics:
    h, w = shape
    if intr.width and intr.width != w:
        s = w / intr.width
        if abs(s * (intr.height or h) - h) > 0.5:
            raise RgbdError(f"{where}: depth is {w}x{h} but the intrinsics are for {intr.width}x{intr.height}; "
                            "give the right --camera or intrinsics")
        intr = intr.scaled(s, "center")
    return intr


def _reason(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    return msg[:200]


def _magic(path: Path, n: int = 16) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError as e:
        raise RgbdError(f"{path}: cannot read it ({e.strerror}); check the path and its permissions") from None


def _bag_storage(path: Path) -> str | None:
    """'ros1', 'sqlite3' or 'mcap' from a file's first bytes (None: none of them)."""
    m = _magic(path)
    if m.startswith(b"#ROSBAG V2.0"):
        return "ros1"
    if m.startswith(b"SQLite format 3\x00"):
        return "sqlite3"
    if m.startswith(b"\x89MCAP"):
        return "mcap"
    return None


class RecordingState:
    """What a recording is and what reading it found: the path, ``kind`` and ``storage``, the
    topics and the camera options asked for, and what the readers set (``depth_encoding``,
    ``units``, ``skipped``, ``backend``). :class:`rgbd_repair.io.recordings.open.Recording` adds
    the reading; the readers take this, below them all."""

    def __init__(self, path, kind: str, storage: str | None, depth_topic=None, rgb_topic=None, info_topic=None,
                 camera: str | None = None, depth_format: str | None = None, intrinsics: Intrinsics | None = None):
        self.path, self.kind, self.storage = Path(path), kind, storage
        self.depth_topic, self.rgb_topic, self.info_topic = depth_topic, rgb_topic, info_topic
        self.camera, self.depth_format, self.intrinsics = camera, depth_format, intrinsics
        self.skipped = 0
        self.depth_encoding: str | None = None
        self.nan_missing = False   # 32FC1 input marked missing pixels with NaN
        self.units = RS_DEPTH_UNITS  # metres per 16-bit depth unit (ROS: millimetres; RealSense: its depth scale)
        self.backend = None  # realsense: "pyrealsense2" or "rosbags"

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, kind={self.kind!r}, storage={self.storage!r})"
