"""Recordings and sequences: RealSense recordings, ROS 1 / ROS 2 bags and folders with camera poses,
read as an iterator of :class:`RecordedFrame` (in the style of Open3D's and librealsense's readers),
and the repaired sequence written back as a bag of the same kind or a folder of 16-bit PNGs.

Inputs (:func:`detect_kind` tells them apart by content, not by extension):

``realsense``  a RealSense recording (``.db3`` from SDK 2.55+, ``.bag`` from older SDKs), played
               back with ``pyrealsense2`` (not in real time: every frame), depth aligned to the
               colour with the SDK's ``rs.align``, depth scale and intrinsics from the stream
               profiles. A recording the SDK cannot open (a ROS 1 ``.bag`` for SDK 2.59) is read
               with ``rosbags`` in the SDK's topic layout and aligned here (pinhole, no distortion).
``ros1``       a ROS 1 ``.bag``; ``ros2`` a ROS 2 bag (a folder with ``metadata.yaml``, a
               ``.db3`` or a ``.mcap``), both through ``rosbags``: a ``sensor_msgs/Image`` depth
               topic (``16UC1``/``mono16`` millimetres or ``32FC1`` metres), a colour topic
               (``rgb8``/``bgr8``/``rgba8``/``bgra8``) and ``sensor_msgs/CameraInfo``, paired by
               header time stamp (nearest colour within half a frame period, at least 20 ms).
``tum``        a TUM RGB-D folder: an association file (``ts rgb ts depth``), TUM's ``rgb.txt``
               and ``depth.txt``, or ``rgb/`` and ``depth/`` with the same file stems; poses from
               ``groundtruth.txt`` (nearest sample, |dt| < 20 ms; otherwise the frame has none).
``7scenes``    a 7-Scenes folder: ``frame-N.color.png``, ``frame-N.depth.png``,
               ``frame-N.pose.txt`` side by side, or ``rgb/``, ``depth/``, ``pose/``.

Depth is float32 metres inside; on output it is the input's own encoding (``16UC1`` stays
millimetres, ``32FC1`` stays metres, a folder keeps its depth format). Poses are 4x4
camera-to-world matrices (metres).
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from typing import Iterator

from ...core.cameras import get_camera
from ...core.errors import RgbdError
from ...core.geometry import Intrinsics
from .bags import _any_reader, _bag_events, bag_depth_count
from .folders import _folder_frames, folder_frame_count
from .frame import RecordedFrame, RecordingState, _bag_storage
from .realsense import _realsense_frames


def _folder_kind(path: Path) -> str | None:
    if (path / "metadata.yaml").is_file() or any(_bag_storage(p) in ("sqlite3", "mcap")
                                                  for p in sorted(path.iterdir()) if p.is_file() and p.suffix in (".db3", ".mcap")):
        return "ros2"
    if (path / "groundtruth.txt").is_file() or (path / "associations.txt").is_file() or (path / "camera.json").is_file():
        return "tum"
    if (path / "pose").is_dir() or any(path.glob("frame-*.pose.txt")) or any(path.glob("frame-*.depth.png")):
        return "7scenes"
    if (path / "rgb").is_dir() and (path / "depth").is_dir():
        return "tum"
    return None


def detect_kind(path: str | os.PathLike) -> tuple[str, str | None]:
    """``(kind, storage)``: kind one of realsense, ros1, ros2, tum, 7scenes; storage the bag's
    container (ros1, sqlite3, mcap) or None for a folder sequence. Decided by content."""
    path = Path(path)
    if not path.exists():
        raise RgbdError(f"{path}: no such file or folder; check --input")
    if path.is_dir():
        kind = _folder_kind(path)
        if kind is None:
            raise RgbdError(f"{path}: not a ROS 2 bag folder (metadata.yaml, .db3, .mcap), a TUM folder "
                            "(groundtruth.txt / associations, rgb/ depth/) or a 7-Scenes folder (frame-N.pose.txt); "
                            "point --input at the recording itself")
        if kind != "ros2":
            return kind, None
        files = sorted(p for p in path.iterdir() if p.is_file() and _bag_storage(p) in ("sqlite3", "mcap"))
        storage = _bag_storage(files[0]) if files else "sqlite3"
        return ("realsense" if _is_realsense_layout(path, storage) else "ros2"), storage
    storage = _bag_storage(path)
    if storage is None:
        raise RgbdError(f"{path}: not a ROS 1 bag, a ROS 2 bag (SQLite .db3 or .mcap) or a RealSense recording "
                        "(its first bytes match none of them); give a recording or a sequence folder")
    base = "ros1" if storage == "ros1" else "ros2"
    return ("realsense" if _is_realsense_layout(path, storage) else base), storage


def _is_realsense_layout(path: Path, storage: str) -> bool:
    """The RealSense SDK's topic layout: /device_0/sensor_N/<Stream>_N/image/data."""
    try:
        with _any_reader(path) as reader:
            return any(c.topic.startswith("/device_0/") for c in reader.connections)
    except RgbdError:
        if storage == "sqlite3":  # a bag rosbags cannot parse (e.g. no metadata): look at the tables

            files = [path] if path.is_file() else sorted(path.glob("*.db3"))
            try:
                con = sqlite3.connect(f"file:{files[0]}?mode=ro", uri=True)
                names = [r[0] for r in con.execute("select name from topics")]
                con.close()
                return any(n.startswith("/device_0/") for n in names)
            except Exception:  # noqa: BLE001 - unreadable: the reader will say why
                return False
        return False


class Recording(RecordingState):
    """A sequence to read: ``for frame in rec: ...`` (or :meth:`frames`). ``kind``, ``storage``,
    ``depth_encoding`` (bags: the depth topic's encoding; folders: the depth format's name) and,
    after iteration, ``skipped`` (frames that could not be paired) are attributes
    (:class:`RecordingState`, what the readers fill in)."""

    def __iter__(self) -> Iterator[RecordedFrame]:
        return self.frames()

    def frames(self) -> Iterator[RecordedFrame]:
        if self.kind in ("tum", "7scenes"):
            yield from _folder_frames(self)
        elif self.kind == "realsense":
            yield from _realsense_frames(self)
        else:
            for ev in _bag_events(self):
                if ev[0] == "frame":
                    yield ev[1]

    def frame_count(self) -> int | None:
        """How many frames the recording holds, for a progress bar's total: a folder's pairs, a
        bag's depth messages; None where that is not known before reading (the count of frames
        with both depth and colour may be lower)."""
        try:
            if self.kind in ("tum", "7scenes"):
                return folder_frame_count(self)
            return bag_depth_count(self)
        except (RgbdError, OSError, ValueError, KeyError):
            return None


def open_recording(path: str | os.PathLike, depth_topic: str | None = None, rgb_topic: str | None = None,
                   info_topic: str | None = None, camera: str | None = None, depth_format: str | None = None,
                   intrinsics: Intrinsics | None = None) -> Recording:
    """Open a RealSense recording, a ROS 1 / ROS 2 bag or a TUM / 7-Scenes folder (kind told by
    content). ``camera`` / ``depth_format`` / ``intrinsics`` apply where the recording does not
    carry them (folders; a bag without CameraInfo)."""
    kind, storage = detect_kind(path)
    return Recording(path, kind, storage, depth_topic, rgb_topic, info_topic, camera, depth_format, intrinsics)


def read_frames(path: str | os.PathLike, **kwargs) -> Iterator[RecordedFrame]:
    """``open_recording(path, **kwargs).frames()``."""
    return open_recording(path, **kwargs).frames()


def camera_kind_of(rec: Recording, camera: str | None = None) -> str | None:
    """The camera kind (:class:`rgbd_repair.core.cameras.Camera` ``kind``) of a recording: the
    ``--camera`` preset's, else TUM's and 7-Scenes' own (structured light), else None."""

    if camera:
        return get_camera(camera).kind or None
    return "structured_light" if rec.kind in ("tum", "7scenes") else None
