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

import json
import os
import re
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import RgbdError
from .geometry import INTRINSICS_PRESETS, Intrinsics

__all__ = ["RecordedFrame", "Recording", "open_recording", "read_frames", "detect_kind", "repair_recording",
           "read_trajectory", "quaternion_to_matrix", "require", "camera_kind_of"]

EXTRAS = {"pyrealsense2": "recordings", "rosbags": "recordings", "open3d": "mesh", "rerun": "viewer"}
POSE_MAX_DT = 0.020   # TUM's associate.py practice
PAIR_MIN_DT = 0.020   # colour paired with depth within max(this, half a frame period)
DEPTH_ENCODINGS = {"16UC1": "mm", "mono16": "mm", "32FC1": "m"}
COLOUR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}
RS_DEPTH_UNITS = 0.001


def require(module: str):
    """Import an optional dependency, or raise the one line naming the extra that brings it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        extra = EXTRAS.get(top, "all")
        pip = {"rerun": "rerun-sdk"}.get(top, top)
        why = "" if isinstance(e, ModuleNotFoundError) and (e.name or "").split(".")[0] == top else f" (importing it failed: {e})"
        raise RgbdError(f"this needs {pip}: pip install 'rgbd-repair[{extra}]' (or pip install {pip}){why}") from None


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


# ----------------------------------------------------------------------------- poses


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
    from scipy.spatial.transform import Rotation

    from .io import write_bytes_atomic

    lines = ["# timestamp tx ty tz qx qy qz qw (camera to world, metres)"]
    for t, T in zip(stamps, poses):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
        lines.append(f"{t:.6f} " + " ".join(f"{v:.6f}" for v in (*T[:3, 3], *q)))
    write_bytes_atomic(path, ("\n".join(lines) + "\n").encode())


# ----------------------------------------------------------------------------- kinds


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
            import sqlite3

            files = [path] if path.is_file() else sorted(path.glob("*.db3"))
            try:
                con = sqlite3.connect(f"file:{files[0]}?mode=ro", uri=True)
                names = [r[0] for r in con.execute("select name from topics")]
                con.close()
                return any(n.startswith("/device_0/") for n in names)
            except Exception:  # noqa: BLE001 - unreadable: the reader will say why
                return False
        return False


# ----------------------------------------------------------------------------- Recording


class Recording:
    """A sequence to read: ``for frame in rec: ...`` (or :meth:`frames`). ``kind``, ``storage``,
    ``depth_encoding`` (bags: the depth topic's encoding; folders: the depth format's name) and,
    after iteration, ``skipped`` (frames that could not be paired) are attributes."""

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

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, kind={self.kind!r}, storage={self.storage!r})"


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


# ----------------------------------------------------------------------------- folders


def _folder_defaults(rec: Recording, kind: str) -> tuple[str, Intrinsics]:
    """Depth format and intrinsics of a folder: --depth-format / intrinsics given, else --camera's,
    else camera.json (written by ``repair`` into its output folders), else the dataset's own."""
    from .cameras import get_camera

    preset = "tum" if kind == "tum" else "7scenes"
    json_fmt, json_intr = None, None
    cam_json = rec.path / "camera.json"
    if cam_json.is_file():
        from .geometry import load_intrinsics

        try:
            obj = json.loads(cam_json.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RgbdError(f"{cam_json}: not a readable JSON file ({e}); remove it or fix it") from None
        json_fmt = obj.get("depth_format")
        if "fx" in obj or "intrinsic_matrix" in obj:
            json_intr = load_intrinsics(cam_json)
    cam = get_camera(rec.camera) if rec.camera else None
    fmt = rec.depth_format or (cam.depth_format if cam else None) or json_fmt or get_camera(preset).depth_format
    intr = rec.intrinsics or (INTRINSICS_PRESETS.get(cam.name) if cam else None) or json_intr or INTRINSICS_PRESETS[preset]
    return fmt, intr


def _tum_pairs(root: Path) -> list[tuple[float, Path, Path]]:
    """(depth timestamp, rgb, depth) of a TUM folder."""
    for name in ("associations.txt", "associate.txt", "assoc.txt", "associations_rgbd.txt"):
        assoc = root / name
        if assoc.is_file():
            pairs = []
            for n, line in enumerate(assoc.read_text().splitlines(), 1):
                if not line.strip() or line.startswith("#"):
                    continue
                v = line.split()
                if len(v) < 4:
                    raise RgbdError(f"{assoc}:{n}: expected 'ts rgb_path ts depth_path' (TUM associate.py output)")
                a, b = (v[0], v[1], v[2], v[3]), None
                # associate.py writes rgb first; some tools write depth first: tell by the folder name
                if "depth" in v[1] and "rgb" in v[3]:
                    a = (v[2], v[3], v[0], v[1])
                pairs.append((float(a[2]), root / a[1], root / a[3]))
            return pairs
    if (root / "rgb.txt").is_file() and (root / "depth.txt").is_file():
        def lst(p):
            out = []
            for line in p.read_text().splitlines():
                if line.strip() and not line.startswith("#"):
                    t, f = line.split()[:2]
                    out.append((float(t), root / f))
            return out
        rgbs, depths = lst(root / "rgb.txt"), lst(root / "depth.txt")
        rt = np.array([t for t, _ in rgbs])
        pairs = []
        for t, d in depths:
            j = int(np.argmin(np.abs(rt - t)))
            if abs(rt[j] - t) < POSE_MAX_DT:
                pairs.append((t, rgbs[j][1], d))
        return pairs
    rgb_dir, depth_dir = root / "rgb", root / "depth"
    if rgb_dir.is_dir() and depth_dir.is_dir():
        rgbs = {p.stem: p for p in rgb_dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")}
        pairs = []
        for d in sorted(depth_dir.iterdir()):
            if d.stem in rgbs and d.suffix.lower() in (".png", ".pgm", ".npy", ".pfm"):
                try:
                    t = float(d.stem)
                except ValueError:
                    t = float(len(pairs))
                pairs.append((t, rgbs[d.stem], d))
        pairs.sort(key=lambda p: p[0])
        return pairs
    raise RgbdError(f"{root}: a TUM folder needs associations.txt, rgb.txt + depth.txt, or rgb/ and depth/ "
                    "with the same file names")


def _7scenes_items(root: Path) -> list[tuple[str, Path, Path, Path | None]]:
    items = []
    if (root / "depth").is_dir():
        for d in sorted((root / "depth").glob("frame-*.png")):
            stem = d.stem.replace(".depth", "")
            rgb = next((p for p in ((root / "rgb") / f"{stem}{e}" for e in (".color.png", ".png", ".jpg", ".color.jpg"))
                        if p.is_file()), None)
            pose = next((p for p in ((root / "pose") / f"{stem}{e}" for e in (".pose.txt", ".txt")) if p.is_file()), None)
            if rgb is not None:
                items.append((stem, rgb, d, pose))
    else:
        for d in sorted(root.glob("frame-*.depth.png")):
            stem = d.name[: -len(".depth.png")]
            rgb = root / f"{stem}.color.png"
            pose = root / f"{stem}.pose.txt"
            if rgb.is_file():
                items.append((stem, rgb, d, pose if pose.is_file() else None))
    if not items:
        raise RgbdError(f"{root}: no 7-Scenes frames (frame-N.color.png + frame-N.depth.png, or rgb/ depth/ pose/)")
    return items


def _read_pose_matrix(path: Path) -> np.ndarray:
    try:
        T = np.loadtxt(path, dtype=np.float64)
    except Exception:  # noqa: BLE001
        raise RgbdError(f"{path}: not a 4x4 pose matrix (16 numbers)") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise RgbdError(f"{path}: not a 4x4 pose matrix (16 numbers), got shape {T.shape}")
    return T


def _folder_frames(rec: Recording) -> Iterator[RecordedFrame]:
    from .io import read_depth, read_rgb

    fmt, intr = _folder_defaults(rec, rec.kind)
    rec.depth_encoding = fmt
    if rec.kind == "tum":
        pairs = _tum_pairs(rec.path)
        traj = None
        for name in ("groundtruth.txt", "trajectory.txt"):
            if (rec.path / name).is_file():
                traj = read_trajectory(rec.path / name)
                break
        items = [(f"{t:.6f}" if d.stem.replace(".", "").isdigit() else d.stem, t, r, d,
                  None if traj is None else nearest_pose(*traj, t)) for t, r, d in pairs]
    else:
        items = [(stem, float(i), r, d, _read_pose_matrix(p) if p else None)
                 for i, (stem, r, d, p) in enumerate(_7scenes_items(rec.path))]
    if not items:
        raise RgbdError(f"{rec.path}: no frames found")
    for i, (name, t, r, d, pose) in enumerate(items):
        depth = read_depth(d, fmt)
        rgb = read_rgb(r)
        yield RecordedFrame(rgb, depth, t, _fit_intrinsics(intr, depth.shape, d), pose, i, d.stem,
                            {"rgb_path": r, "depth_path": d})


def _fit_intrinsics(intr: Intrinsics, shape: tuple[int, int], where: object) -> Intrinsics:
    h, w = shape
    if intr.width and intr.width != w:
        s = w / intr.width
        if abs(s * (intr.height or h) - h) > 0.5:
            raise RgbdError(f"{where}: depth is {w}x{h} but the intrinsics are for {intr.width}x{intr.height}; "
                            "give the right --camera or intrinsics")
        intr = intr.scaled(s, "center")
    return intr


# ----------------------------------------------------------------------------- bags (rosbags)


_SUFFIX = {"ros1": ".bag", "sqlite3": ".db3", "mcap": ".mcap"}


class _BagReader:
    """rosbags' AnyReader on a bag told by content: a file whose name does not end in its
    container's suffix is read through a link that does; a folder without metadata.yaml
    through its storage file."""

    def __init__(self, path: Path):
        self.path = path
        self.tmp = None
        self.reader = None

    def __enter__(self):
        import tempfile

        highlevel = require("rosbags.highlevel")
        typesys = require("rosbags.typesys")
        p = self.path
        storage = _bag_storage(p) if p.is_file() else None
        if p.is_dir() and not (p / "metadata.yaml").is_file():
            files = sorted(f for f in p.iterdir() if f.is_file() and _bag_storage(f) in ("sqlite3", "mcap"))
            if not files:
                raise RgbdError(f"{p}: a ROS 2 bag folder without metadata.yaml or a .db3/.mcap file")
            p, storage = files[0], _bag_storage(files[0])
        if storage is not None and p.suffix != _SUFFIX[storage]:
            self.tmp = tempfile.TemporaryDirectory(prefix="rgbd-repair-bag-")
            link = Path(self.tmp.name) / f"input{_SUFFIX[storage]}"
            os.symlink(p.resolve(), link)
            p = link
        store = typesys.get_typestore(typesys.Stores.ROS1_NOETIC if storage == "ros1" else typesys.Stores.ROS2_HUMBLE)
        self.default_typestore = store
        try:
            self.reader = highlevel.AnyReader([p], default_typestore=store)
            self.reader.open()
        except Exception as e:  # noqa: BLE001 - rosbags raises several types for a bad file
            self._cleanup()
            raise RgbdError(f"{self.path}: not a readable bag ({_reason(e)}); the file may be truncated or "
                            "damaged: re-record or re-copy it") from None
        return self.reader

    def _cleanup(self):
        if self.tmp is not None:
            self.tmp.cleanup()
            self.tmp = None

    def __exit__(self, *exc):
        try:
            if self.reader is not None and self.reader.stack is not None:
                self.reader.close()
        except Exception:  # noqa: BLE001
            pass
        self._cleanup()
        return False


def _any_reader(path: Path) -> _BagReader:
    return _BagReader(Path(path))


def _reason(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    return msg[:200]


def _stamp(msg, t_ns: int) -> float:
    """The header time stamp in seconds (the bag's receive time where the stamp is zero)."""
    st = getattr(getattr(msg, "header", None), "stamp", None)
    if st is not None:
        s = float(st.sec) + 1e-9 * float(st.nanosec)
        if s > 0:
            return s
    return t_ns * 1e-9


def image_to_array(msg, where: object = "image") -> np.ndarray:
    """A ``sensor_msgs/Image`` as an array: uint16 HxW (16UC1/mono16), float32 HxW (32FC1),
    uint8 HxWx3 RGB (rgb8/bgr8/rgba8/bgra8)."""
    enc, h, w, step = msg.encoding, int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h * step > data.size or h == 0 or w == 0:
        raise RgbdError(f"{where}: a {w}x{h} {enc} image with {data.size} bytes, expected {h * step}; "
                        "the message is damaged")
    rows = data[: h * step].reshape(h, step)
    if enc in ("16UC1", "mono16"):
        dt = ">u2" if msg.is_bigendian else "<u2"
        return np.ascontiguousarray(rows[:, : 2 * w]).view(dt).reshape(h, w).astype(np.uint16)
    if enc == "32FC1":
        dt = ">f4" if msg.is_bigendian else "<f4"
        return np.ascontiguousarray(rows[:, : 4 * w]).view(dt).reshape(h, w).astype(np.float32)
    if enc in COLOUR_ENCODINGS:
        ch, bgr = COLOUR_ENCODINGS[enc]
        img = rows[:, : ch * w].reshape(h, w, ch)[:, :, :3]
        return np.ascontiguousarray(img[:, :, ::-1] if bgr else img)
    if enc in ("mono8", "8UC1"):
        g = rows[:, :w]
        return np.repeat(g[:, :, None], 3, 2)
    raise RgbdError(f"{where}: image encoding {enc!r} is not supported; depth: 16UC1, mono16, 32FC1; "
                    f"colour: {', '.join(COLOUR_ENCODINGS)}, mono8")


def depth_to_metres(arr: np.ndarray, encoding: str, units: float = RS_DEPTH_UNITS) -> np.ndarray:
    """Depth message values to float32 metres (0 = missing): 16-bit in ``units`` metres
    (millimetres for ROS), 32FC1 metres with NaN/inf/<=0 as missing."""
    if encoding == "32FC1":
        d = np.where(np.isfinite(arr) & (arr > 0), arr, 0.0)
        return d.astype(np.float32)
    return (arr.astype(np.float64) * units).astype(np.float32)


def depth_from_metres(depth: np.ndarray, encoding: str, estimated: np.ndarray | None, nan_missing: bool = False,
                      units: float = RS_DEPTH_UNITS, where: object = "depth") -> np.ndarray:
    """float metres back to the message's own encoding (16-bit units or 32FC1 metres); measured
    values that do not fit are refused, estimates clipped into the range."""
    from .io import DepthFormat

    if encoding == "32FC1":
        d = np.asarray(depth, np.float32)
        return np.where(d > 0, d, np.nan if nan_missing else 0.0).astype(np.float32)
    fmt = DepthFormat(f"{encoding} ({units:g} m)", "scale", 16, 1.0 / units)
    return fmt.from_metres(fmt.check_range(depth, where, estimated))


def _msg_intrinsics(msg) -> Intrinsics:
    K = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, np.float64).reshape(3, 3)
    return Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(msg.width), int(msg.height))


def _first_message(reader, conn):
    for c, t, raw in reader.messages(connections=[conn]):
        return reader.deserialize(raw, c.msgtype)
    return None


def _choose_topics(reader, rec: Recording, use_info: bool = True):
    """(depth connections, colour connections, info connections) by --*-topic, else by message
    type and encoding; several candidates without a choice are refused with the list."""
    images = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/Image"]
    infos = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/CameraInfo"]
    topics = sorted({c.topic for c in reader.connections})

    def pick(name: str, given: str | None, cands: list, what: str, opt: str):
        if given is not None:
            sel = [c for c in reader.connections if c.topic == given]
            if not sel:
                raise RgbdError(f"{rec.path}: no topic {given!r}; the bag has {', '.join(topics)}")
            return sel
        names = sorted({c.topic for c in cands})
        if not names:
            return []
        if len(names) > 1:
            raise RgbdError(f"{rec.path}: several {what} topics ({', '.join(names)}); choose one with {opt}")
        return [c for c in cands if c.topic == names[0]]

    encodings = {}
    for c in images:
        if c.topic not in encodings:
            m = _first_message(reader, c)
            encodings[c.topic] = None if m is None else m.encoding
    depth_c = pick("depth", rec.depth_topic, [c for c in images if encodings.get(c.topic) in DEPTH_ENCODINGS
                                              and not c.topic.endswith("_repaired")],
                   "depth image (16UC1/mono16/32FC1)", "--depth-topic")
    if not depth_c:
        raise RgbdError(f"{rec.path}: no depth image topic (sensor_msgs/Image in 16UC1, mono16 or 32FC1) among "
                        f"{', '.join(topics) or 'no topics'}; name it with --depth-topic")
    rgb_c = pick("colour", rec.rgb_topic, [c for c in images if encodings.get(c.topic) in COLOUR_ENCODINGS],
                 "colour image (rgb8/bgr8)", "--rgb-topic")
    if not rgb_c:
        raise RgbdError(f"{rec.path}: no colour image topic (sensor_msgs/Image in rgb8 or bgr8) among "
                        f"{', '.join(topics)}; name it with --rgb-topic")
    if not use_info:
        info_c = []
    elif rec.info_topic is not None:
        info_c = pick("info", rec.info_topic, infos, "", "")
    else:
        ns = {c.topic: c.topic.rsplit("/", 1)[0] for c in infos}
        dns, cns = depth_c[0].topic.rsplit("/", 1)[0], rgb_c[0].topic.rsplit("/", 1)[0]
        names = sorted(set(ns))
        if len(names) <= 1:
            info_c = infos
        elif [t for t in names if ns[t] == dns]:
            info_c = [c for c in infos if ns[c.topic] == dns]
        elif [t for t in names if ns[t] == cns]:
            info_c = [c for c in infos if ns[c.topic] == cns]
        else:
            raise RgbdError(f"{rec.path}: several CameraInfo topics ({', '.join(names)}) and none beside the "
                            "depth topic; choose one with --info-topic")
    return depth_c, rgb_c, info_c


def _bag_events(rec: Recording, copy: bool = False, use_info: bool = True):
    """Events of a bag in time order: ("raw", conn, t_ns, rawdata) for every message when ``copy``,
    ("frame", RecordedFrame) for each depth message paired with a colour one, and
    ("meta", dict) once the topics are chosen."""
    with _any_reader(rec.path) as reader:
        depth_c, rgb_c, info_c = _choose_topics(reader, rec, use_info)
        depth_ids = {c.id for c in depth_c}
        rgb_ids = {c.id for c in rgb_c}
        info_ids = {c.id for c in info_c}
        yield ("meta", {"reader": reader, "depth": depth_c, "rgb": rgb_c, "info": info_c})
        conns = reader.connections if copy else depth_c + rgb_c + info_c
        pending: list[tuple[float, int, object]] = []
        colours: list[tuple[float, np.ndarray]] = []
        stamps: list[float] = []
        intr = rec.intrinsics
        if intr is None and rec.camera:
            from .cameras import get_camera

            intr = INTRINSICS_PRESETS.get(get_camera(rec.camera).name)
        index = 0

        def tol() -> float:
            if len(stamps) < 2:
                return PAIR_MIN_DT
            return max(PAIR_MIN_DT, 0.5 * float(np.median(np.diff(stamps[-20:]))))

        def ready(final: bool):
            nonlocal index
            while pending:
                s, t_ns, msg = pending[0]
                if not final and not (colours and colours[-1][0] > s + tol()):
                    return
                pending.pop(0)
                best = min(colours, key=lambda c: abs(c[0] - s)) if colours else None
                if best is None or abs(best[0] - s) > tol():
                    rec.skipped += 1
                    continue
                arr = image_to_array(msg, f"{rec.path}: {depth_c[0].topic} at {s:.6f}")
                depth = depth_to_metres(arr, msg.encoding, rec.units)
                if rec.depth_encoding is None:
                    rec.depth_encoding = msg.encoding
                    rec.nan_missing = msg.encoding == "32FC1" and bool(np.isnan(arr).any())
                frame = RecordedFrame(best[1], depth, s, _fit_intrinsics(intr, depth.shape, rec.path) if intr else None,
                                      None, index, f"{s:.6f}", {"msg": msg, "t_ns": t_ns, "encoding": msg.encoding})
                index += 1
                yield ("frame", frame)

        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                if copy:
                    yield ("raw", conn, t_ns, raw)
                if conn.id in depth_ids:
                    msg = reader.deserialize(raw, conn.msgtype)
                    s = _stamp(msg, t_ns)
                    stamps.append(s)
                    pending.append((s, t_ns, msg))
                elif conn.id in rgb_ids:
                    msg = reader.deserialize(raw, conn.msgtype)
                    colours.append((_stamp(msg, t_ns), image_to_array(msg, f"{rec.path}: {conn.topic}")))
                    del colours[:-30]
                elif conn.id in info_ids:
                    intr = _msg_intrinsics(reader.deserialize(raw, conn.msgtype))
                else:
                    continue
                yield from ready(False)
        except RgbdError:
            raise
        except Exception as e:  # noqa: BLE001 - a damaged bag raises anything from sqlite to struct
            raise RgbdError(f"{rec.path}: unreadable after {index} frames ({_reason(e)}); the bag is truncated "
                            "or damaged: re-record or re-copy it") from None
        yield from ready(True)


# ----------------------------------------------------------------------------- RealSense


def align_depth_to_colour(depth: np.ndarray, K_depth: Intrinsics, K_colour: Intrinsics, T_colour_depth: np.ndarray,
                          colour_shape: tuple[int, int]) -> np.ndarray:
    """Depth re-projected into the colour camera (pinhole, no distortion; the nearest surface wins
    where several depth pixels land on one colour pixel): what ``rs.align(rs.stream.color)`` does,
    for recordings the SDK cannot open. ``T_colour_depth`` maps depth-camera points to colour-camera
    points (4x4, metres)."""
    h, w = colour_shape
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    P = np.stack([(u - K_depth.cx) * z / K_depth.fx, (v - K_depth.cy) * z / K_depth.fy, z], 1)
    Q = P @ T_colour_depth[:3, :3].T + T_colour_depth[:3, 3]
    ok = Q[:, 2] > 1e-6
    Q = Q[ok]
    uc = np.rint(Q[:, 0] * K_colour.fx / Q[:, 2] + K_colour.cx).astype(np.int64)
    vc = np.rint(Q[:, 1] * K_colour.fy / Q[:, 2] + K_colour.cy).astype(np.int64)
    inside = (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, vc[inside] * w + uc[inside], Q[inside, 2])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(h, w).astype(np.float32)


def _transform_matrix(msg) -> np.ndarray:
    T = np.eye(4)
    r, t = msg.rotation, msg.translation
    T[:3, :3] = quaternion_to_matrix(r.x, r.y, r.z, r.w)
    T[:3, 3] = (t.x, t.y, t.z)
    return T


_RS_TOPIC = re.compile(r"^/device_0/sensor_\d+/(Depth|Color)_0/(image/data|info/camera_info|image/camera_info|tf/\w+)$")
_RS_UNITS = re.compile(r"^/device_0/sensor_\d+/option/Depth[ _]Units/value$")


def _realsense_frames(rec: Recording) -> Iterator[RecordedFrame]:
    """The SDK's playback where it opens the file, else the SDK's topic layout through rosbags."""
    rs = require("pyrealsense2")
    try:
        it = _realsense_sdk_frames(rec, rs)
        first = next(it, None)
    except _SdkCannotOpen:
        rec.backend = "rosbags"
        yield from _realsense_bag_frames(rec)
        return
    rec.backend = "pyrealsense2"
    if first is not None:
        yield first
        yield from it


class _SdkCannotOpen(Exception):
    pass


def _rs_colour(frame, rs) -> np.ndarray:
    a = np.asanyarray(frame.get_data())
    fmt = frame.get_profile().format()
    if fmt == rs.format.rgb8:
        return np.array(a)
    if fmt == rs.format.bgr8:
        return np.ascontiguousarray(a[:, :, ::-1])
    if fmt == rs.format.rgba8:
        return np.ascontiguousarray(a[:, :, :3])
    if fmt == rs.format.bgra8:
        return np.ascontiguousarray(a[:, :, 2::-1])
    if fmt == rs.format.yuyv:
        import cv2

        return cv2.cvtColor(np.asarray(a).reshape(a.shape[0], -1, 2), cv2.COLOR_YUV2RGB_YUYV)
    raise RgbdError(f"colour format {fmt} is not supported; record rgb8, bgr8, rgba8, bgra8 or yuyv")


def _realsense_sdk_frames(rec: Recording, rs) -> Iterator[RecordedFrame]:
    pipe, cfg = rs.pipeline(), rs.config()
    try:
        cfg.enable_device_from_file(str(rec.path), repeat_playback=False)
        profile = cfg.resolve(pipe)  # the playback device, set up before it starts playing
    except RuntimeError as e:
        rec.sdk_error = _reason(e)
        raise _SdkCannotOpen() from None
    started = False
    try:
        dev = profile.get_device()
        playback = dev.as_playback()
        playback.set_real_time(False)  # every frame, at the speed the consumer reads them
        streams = {s.stream_type(): s for s in profile.get_streams()}
        if rec.storage == "ros1" and not (rs.stream.depth in streams and rs.stream.color in streams):
            rec.sdk_error = "the SDK found no depth and colour streams in it"
            raise _SdkCannotOpen()  # an old .bag the SDK reads only in part: the topic layout through rosbags
        if rs.stream.depth not in streams:
            raise RgbdError(f"{rec.path}: the recording has no depth stream; record depth and colour")
        if rs.stream.color not in streams:
            raise RgbdError(f"{rec.path}: the recording has no colour stream, which the repair is guided by; "
                            "record depth and colour")
        rec.units = float(dev.first_depth_sensor().get_depth_scale())
        rec.depth_encoding = "z16"
        ci = streams[rs.stream.color].as_video_stream_profile().get_intrinsics()
        intr = Intrinsics(ci.fx, ci.fy, ci.ppx, ci.ppy, ci.width, ci.height)
        align = rs.align(rs.stream.color)
        dprof = streams[rs.stream.depth].as_video_stream_profile()
        di, ex = dprof.get_intrinsics(), dprof.get_extrinsics_to(streams[rs.stream.color])
        registered = ((di.width, di.height, di.fx, di.fy, di.ppx, di.ppy) == (ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
                      and np.allclose(ex.rotation, np.eye(3).reshape(-1)) and np.allclose(ex.translation, 0))
        if registered:  # depth already aligned to the colour (e.g. written by repair): keep it as it is
            align = None
        index, misses, seen = 0, 0, set()
        fps = streams[rs.stream.depth].fps() or 30
        tol = max(PAIR_MIN_DT, 0.5 / fps)
        try:
            active = pipe.start(cfg)
        except RuntimeError as e:
            rec.sdk_error = _reason(e)
            raise _SdkCannotOpen() from None
        started = True
        # again on the started device, as the SDK's examples do: set on the resolved device alone, the
        # playback now and then ran in real time and dropped the frames a slow consumer had not read
        playback = active.get_device().as_playback()
        playback.set_real_time(False)
        while True:
            ok, fs = pipe.try_wait_for_frames(2000)
            if not ok:  # the end, or a busy machine: before the first frame give it 20 s
                stopped = playback.current_status() == rs.playback_status.stopped
                if (stopped and (seen or misses >= 3)) or misses >= 10:
                    break
                misses += 1
                continue
            misses = 0
            if align is not None:
                fs = align.process(fs)
            d, c = fs.get_depth_frame(), fs.get_color_frame()
            if not d or not c:
                rec.skipped += 1
                continue
            # the syncer may hand a depth frame out twice, first with the previous colour frame
            if d.get_frame_number() in seen or abs(d.get_timestamp() - c.get_timestamp()) > 1000.0 * tol:
                continue
            seen.add(d.get_frame_number())
            depth = (np.asanyarray(d.get_data()).astype(np.float64) * rec.units).astype(np.float32)
            rgb = _rs_colour(c, rs)
            ts = d.get_timestamp() / 1000.0
            frame = RecordedFrame(rgb, depth, ts, intr, None, index, f"{ts:.6f}",
                                  {"frame_number": d.get_frame_number()})
            index += 1
            yield frame
    finally:
        if started:
            try:
                pipe.stop()
            except RuntimeError:
                pass


def _realsense_bag_frames(rec: Recording) -> Iterator[RecordedFrame]:
    """A RealSense recording in the SDK's topic layout (ROS 1 .bag of SDK 2.x < 2.55) through rosbags;
    depth aligned to the colour here."""
    with _any_reader(rec.path) as reader:
        topics = {}
        for c in reader.connections:
            m = _RS_TOPIC.match(c.topic)
            if m:
                key = (m.group(1), "tf" if m.group(2).startswith("tf/") else m.group(2).split("/")[-1])
                topics.setdefault(key, c)
            elif _RS_UNITS.match(c.topic):
                topics.setdefault(("Depth", "units"), c)

        def first(key):
            c = topics.get(key)
            return None if c is None else _first_message(reader, c)

        if ("Depth", "data") not in topics:
            raise RgbdError(f"{rec.path}: no /device_0/sensor_N/Depth_0/image/data topic in this RealSense recording "
                            f"(the SDK could not open it either: {getattr(rec, 'sdk_error', '')})")
        if ("Color", "data") not in topics:
            raise RgbdError(f"{rec.path}: the recording has no colour stream, which the repair is guided by; "
                            "record depth and colour")
        units = first(("Depth", "units"))
        if units is not None:
            v = units.data
            rec.units = float(v) if not isinstance(v, str) else float(v.strip() or RS_DEPTH_UNITS)
        info_d = first(("Depth", "camera_info"))
        info_c = first(("Color", "camera_info"))
        tf_d, tf_c = first(("Depth", "tf")), first(("Color", "tf"))
        rec.depth_topic, rec.rgb_topic = topics[("Depth", "data")].topic, topics[("Color", "data")].topic
    if info_d is None or info_c is None:
        raise RgbdError(f"{rec.path}: the recording has no camera_info for depth and colour, needed to align them")
    Kd, Kc = _msg_intrinsics(info_d), _msg_intrinsics(info_c)
    # tf/N: the stream's pose in the reference stream's frame (p_ref = R p + t)
    Td = _transform_matrix(tf_d) if tf_d is not None and hasattr(tf_d, "rotation") else np.eye(4)
    Tc = _transform_matrix(tf_c) if tf_c is not None and hasattr(tf_c, "rotation") else np.eye(4)
    T_cd = np.linalg.inv(Tc) @ Td
    for ev in _bag_events(rec, use_info=False):
        if ev[0] == "frame":
            f = ev[1]
            f.depth = align_depth_to_colour(f.depth, Kd, Kc, T_cd, f.rgb.shape[:2])
            f.intrinsics = Kc
            yield f


class RealSenseWriter:
    """A RealSense recording (``.db3``, what SDK 2.55+ records) written through the SDK: a
    software device with a depth and a colour stream, recorded with ``rs.recorder``. Depth is
    z16 in ``depth_units`` metres; ``depth_intrinsics`` and ``colour_from_depth`` (4x4) describe
    an unaligned depth camera (default: depth registered to the colour). Written under a
    temporary name and renamed on :meth:`close`. Playback may drop the first frame."""

    def __init__(self, path: str | os.PathLike, intrinsics: Intrinsics, depth_units: float = RS_DEPTH_UNITS,
                 fps: int = 30, depth_intrinsics: Intrinsics | None = None, colour_from_depth: np.ndarray | None = None,
                 depth_shape: tuple[int, int] | None = None, colour_shape: tuple[int, int] | None = None):
        rs = self.rs = require("pyrealsense2")
        self.path = Path(path)
        if self.path.suffix.lower() != ".db3":
            raise RgbdError(f"{self.path}: the RealSense SDK records .db3 files (ROS 2 layout); name the output "
                            "*.db3, or end --out with / for a folder of 16-bit PNGs")
        if not self.path.parent.is_dir():
            raise RgbdError(f"{self.path}: the output folder {self.path.parent} does not exist; create it first")
        self.tmp = self.path.with_name(f".{self.path.stem}.partial.db3")
        if self.tmp.exists():
            self.tmp.unlink()
        self.units = float(depth_units)
        ch, cw = colour_shape or (intrinsics.height, intrinsics.width)
        di = depth_intrinsics or intrinsics
        dh, dw = depth_shape or (di.height, di.width)

        def rs_intr(k: Intrinsics, w: int, h: int):
            i = rs.intrinsics()
            i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = w, h, k.fx, k.fy, k.cx, k.cy
            i.model, i.coeffs = rs.distortion.none, [0.0] * 5
            return i

        self.dev = rs.software_device()
        self.ds, self.cs = self.dev.add_sensor("Depth"), self.dev.add_sensor("Color")
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp = rs.stream.depth, 0, 0, dw, dh, fps, 2
        vs.fmt, vs.intrinsics = rs.format.z16, rs_intr(di, dw, dh)
        self.dp = self.ds.add_video_stream(vs)
        self.ds.add_read_only_option(rs.option.depth_units, self.units)
        cs = rs.video_stream()
        cs.type, cs.index, cs.uid, cs.width, cs.height, cs.fps, cs.bpp = rs.stream.color, 0, 1, cw, ch, fps, 3
        cs.fmt, cs.intrinsics = rs.format.rgb8, rs_intr(intrinsics, cw, ch)
        self.cp = self.cs.add_video_stream(cs)
        T = np.eye(4) if colour_from_depth is None else np.asarray(colour_from_depth, np.float64)
        ex = rs.extrinsics()
        ex.rotation = [float(v) for v in T[:3, :3].T.reshape(-1)]  # column-major, as the SDK stores it
        ex.translation = [float(v) for v in T[:3, 3]]
        self.dp.register_extrinsics_to(self.cp, ex)
        self.dev.create_matcher(rs.matchers.default)
        self.recorder = rs.recorder(str(self.tmp), self.dev)
        self.ds.open(self.dp)
        self.cs.open(self.cp)
        self.ds.start(lambda f: None)
        self.cs.start(lambda f: None)
        self.count = 0
        self.closed = False

    def write(self, rgb: np.ndarray, depth_m: np.ndarray, timestamp: float, estimated: np.ndarray | None = None) -> None:
        rs = self.rs
        raw = depth_from_metres(depth_m, "16UC1", estimated, units=self.units, where=self.path)
        rgb = np.ascontiguousarray(rgb, np.uint8)
        for sensor, prof, arr, bpp in ((self.ds, self.dp, np.ascontiguousarray(raw), 2), (self.cs, self.cp, rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = arr.tobytes(), arr.shape[1] * bpp, bpp
            f.timestamp, f.domain, f.frame_number = timestamp * 1000.0, rs.timestamp_domain.hardware_clock, self.count
            f.profile = prof.as_video_stream_profile()
            sensor.on_video_frame(f)
        self.count += 1

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for s in (self.ds, self.cs):
            try:
                s.stop()
                s.close()
            except RuntimeError:
                pass
        del self.recorder  # the recorder writes the file when it is released
        import gc

        gc.collect()
        os.replace(self.tmp, self.path)


# ----------------------------------------------------------------------------- outputs


class _FolderOutput:
    """A TUM-style folder: depth/NAME.png (16-bit, ``fmt``), rgb/NAME.png, error/NAME.png (the
    expected error of each fill, 16-bit mm, where the repair has a confidence), associations.txt,
    camera.json (intrinsics and depth format, read back by :func:`open_recording`) and
    groundtruth.txt when the frames have poses. ``rgbd-repair fuse --input`` reads it."""

    def __init__(self, out: Path, fmt: str, grid: str = "center"):
        from .io import get_format

        self.out, self.fmt, self.grid = out, get_format(fmt), grid
        if self.fmt.kind == "float" or self.fmt.bits != 16:
            self.fmt = get_format("uint16_mm")
        for d in (out, out / "depth", out / "rgb"):
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise RgbdError(f"{d}: cannot create the output folder ({e.strerror}); choose another --out") from None
        self.rows, self.stamps, self.poses, self.names = [], [], [], set()
        self.intr = None

    def write(self, frame: RecordedFrame, res) -> str:
        from .io import write_depth, write_rgb

        name = frame.name or f"{frame.index:06d}"
        if name in self.names:
            name = f"{name}_{frame.index:06d}"
        self.names.add(name)
        est = np.ones(res.depth.shape, bool) if res.measured is None else ~res.measured
        write_depth(self.out / "depth" / f"{name}.png", res.depth, self.fmt, est)
        write_rgb(self.out / "rgb" / f"{name}.png", res.rgb)
        if res.error is not None:  # the confidence: expected absolute error of each fill, 16-bit mm (0: measured)
            (self.out / "error").mkdir(exist_ok=True)
            write_depth(self.out / "error" / f"{name}.png", res.error, "uint16_mm")
        self.rows.append(f"{frame.timestamp:.6f} rgb/{name}.png {frame.timestamp:.6f} depth/{name}.png")
        if frame.pose is not None:
            self.stamps.append(frame.timestamp)
            self.poses.append(frame.pose)
        if frame.intrinsics is not None and self.intr is None:
            self.intr = frame.intrinsics if res.scale == 1 else frame.intrinsics.scaled(res.scale, self.grid)
        return name

    def close(self) -> None:
        from .io import write_bytes_atomic

        write_bytes_atomic(self.out / "associations.txt", ("\n".join(self.rows) + "\n").encode() if self.rows else b"")
        cam = {"depth_format": self.fmt.name}
        if self.intr is not None:
            cam.update(fx=self.intr.fx, fy=self.intr.fy, cx=self.intr.cx, cy=self.intr.cy,
                       width=self.intr.width, height=self.intr.height)
        write_bytes_atomic(self.out / "camera.json", (json.dumps(cam, indent=1) + "\n").encode())
        if self.poses:
            write_trajectory(self.out / "groundtruth.txt", self.stamps, self.poses)


class _BagOutput:
    """A new bag of the input's kind: every input message copied, the repaired depth on
    ``<depth topic>_repaired`` in the input's encoding (and, at --scale > 1, its CameraInfo on
    ``<info topic>_repaired``; with ``confidence``, each fill's expected error on ``<depth
    topic>_error``, 32FC1 metres). Written under a temporary name, renamed on close (also after a
    fault, holding what was read before it)."""

    def __init__(self, out: Path, storage: str, meta: dict, rec: Recording, scale: int, grid: str,
                 confidence: bool = False):
        self.out, self.rec, self.scale, self.grid = out, rec, scale, grid
        self.reader = meta["reader"]
        self.ts = self.reader.typestore
        self.ros1 = storage == "ros1"
        if self.ros1 and out.suffix != ".bag":
            raise RgbdError(f"{out}: the input is a ROS 1 bag; name the output *.bag, or end --out with / for PNGs")
        if not self.ros1 and out.suffix == ".bag":
            raise RgbdError(f"{out}: the input is a ROS 2 bag; name the output folder without .bag (or *.db3, "
                            "*.mcap), or end --out with / for PNGs")
        if out.suffix in (".db3", ".mcap"):
            storage = out.suffix[1:].replace("db3", "sqlite3")
        self.storage = storage
        if not out.parent.is_dir():
            raise RgbdError(f"{out}: the output folder {out.parent} does not exist; create it first")
        if out.is_dir():
            raise RgbdError(f"{out}: exists already; remove it or choose another --out")
        self.tmp = out.with_name(f".{out.name}.partial")
        if self.tmp.is_dir():
            shutil.rmtree(self.tmp)
        elif self.tmp.exists():
            self.tmp.unlink()
        if self.ros1:
            Writer = require("rosbags.rosbag1").Writer
            self.writer = Writer(self.tmp)
        else:
            r2 = require("rosbags.rosbag2")
            plugin = r2.StoragePlugin.MCAP if storage == "mcap" else r2.StoragePlugin.SQLITE3
            self.writer = r2.Writer(self.tmp, version=9, storage_plugin=plugin)
        self.writer.open()
        self.map: dict[int, object] = {}
        by_key: dict[tuple, object] = {}
        for c in self.reader.connections:
            key = (c.topic, c.msgtype, repr(c.ext))
            if key not in by_key:
                by_key[key] = self._add(c.topic, c)
            self.map[c.id] = by_key[key]
        dtopic = meta["depth"][0].topic
        if any(c.topic == f"{dtopic}_repaired" for c in self.reader.connections):
            raise RgbdError(f"{rec.path}: already has a {dtopic}_repaired topic; repair the original recording")
        self.depth_out = self._add(f"{dtopic}_repaired", meta["depth"][0])
        # the confidence: the expected absolute error of each fill, 32FC1 metres (0 at measured pixels)
        self.error_out = self._add(f"{dtopic}_error", meta["depth"][0]) if confidence else None
        self.info_out = None
        if scale > 1 and meta["info"]:
            self.info_out = self._add(f"{meta['info'][0].topic}_repaired", meta["info"][0])
        self.info_msg = None
        self.info_ids = {c.id for c in meta["info"]}

    def _add(self, topic: str, c):
        if self.ros1:
            return self.writer.add_connection(topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                                              callerid=c.ext.callerid, latching=c.ext.latching)
        kw = {}
        if c.msgdef.data and c.digest:
            kw = {"msgdef": c.msgdef.data, "rihs01": c.digest}
        else:
            kw = {"typestore": self.ts}
        ext = c.ext
        return self.writer.add_connection(topic, c.msgtype, serialization_format=getattr(ext, "serialization_format", "cdr"),
                                          offered_qos_profiles=getattr(ext, "offered_qos_profiles", ()), **kw)

    def copy(self, conn, t_ns: int, raw) -> None:
        self.writer.write(self.map[conn.id], t_ns, raw)
        if conn.id in self.info_ids and self.info_out is not None:
            self.info_msg = (conn.msgtype, self.reader.deserialize(raw, conn.msgtype))

    def _ser(self, msg, msgtype: str):
        return self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)

    def write(self, frame: RecordedFrame, res) -> str:
        import dataclasses

        msg, t_ns, enc = frame.meta["msg"], frame.meta["t_ns"], frame.meta["encoding"]
        est = np.ones(res.depth.shape, bool) if res.measured is None else ~res.measured
        arr = depth_from_metres(res.depth, enc, est, self.rec.nan_missing, self.rec.units, where=self.out)
        h, w = arr.shape
        data = np.frombuffer(arr.astype("<f4" if enc == "32FC1" else "<u2").tobytes(), np.uint8)
        out_msg = dataclasses.replace(msg, height=h, width=w, step=w * arr.itemsize, is_bigendian=0, data=data)
        self.writer.write(self.depth_out, t_ns, self._ser(out_msg, self.depth_out.msgtype))
        if self.error_out is not None and res.error is not None:
            err = np.ascontiguousarray(res.error, "<f4")
            err_msg = dataclasses.replace(msg, height=h, width=w, encoding="32FC1", step=w * 4, is_bigendian=0,
                                          data=np.frombuffer(err.tobytes(), np.uint8))
            self.writer.write(self.error_out, t_ns, self._ser(err_msg, self.error_out.msgtype))
        if self.info_out is not None and self.info_msg is not None:
            self.writer.write(self.info_out, t_ns, self._ser(_scaled_info(self.info_msg[1], res.scale, self.grid, msg.header),
                                                             self.info_msg[0]))
        return frame.name

    def close(self) -> None:
        self.writer.close()
        if self.ros1:
            os.replace(self.tmp, self.out)
        elif self.out.suffix in (".db3", ".mcap"):
            f = next(p for p in self.tmp.iterdir() if p.suffix == self.out.suffix)
            os.replace(f, self.out)
            shutil.rmtree(self.tmp, ignore_errors=True)
        else:
            os.replace(self.tmp, self.out)


def _scaled_info(msg, s: int, grid: str, header):
    import dataclasses

    up = hasattr(msg, "K")
    K = np.asarray(msg.K if up else msg.k, np.float64).reshape(3, 3)
    P = np.asarray(msg.P if up else msg.p, np.float64).reshape(3, 4)
    off = (s - 1) / 2.0 if grid == "center" else 0.0
    K2, P2 = K.copy(), P.copy()
    K2[:2] *= s
    P2[:2] *= s
    K2[0, 2] += off
    K2[1, 2] += off
    P2[0, 2] += off
    P2[1, 2] += off
    kw = {("K" if up else "k"): K2.reshape(-1), ("P" if up else "p"): P2.reshape(-1)}
    return dataclasses.replace(msg, header=header, width=msg.width * s, height=msg.height * s, **kw)


# ----------------------------------------------------------------------------- Rerun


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


# ----------------------------------------------------------------------------- repair


def _out_is_folder(out: str) -> bool:
    return str(out).endswith(("/", os.sep))


def repair_recording(rec: Recording, out: str | os.PathLike, repairer, scale: int = 1, grid: str = "center",
                     keep_measured: bool = True, rerun: str | os.PathLike | None = None, progress: bool = False,
                     limit: int | None = None, temporal: bool = False, refine_poses: bool = False) -> dict:
    """Repair every frame of ``rec`` and write the result: a folder of 16-bit PNGs when ``out``
    ends in ``/``; else a bag of the input's kind (ROS 1 .bag; ROS 2 bag folder, .db3 or .mcap) with
    every message copied and the repaired depth on ``<depth topic>_repaired``, or for a RealSense
    recording a RealSense .db3 of the colour and the repaired (aligned) depth. Frames written
    before a fault in the input stay written (the bag is closed with them); the fault is then
    raised as :class:`RgbdError`. ``temporal``: the frames' fills are smoothed toward the
    previous output re-projected with the poses (:class:`rgbd_repair.temporal.TemporalRepairer`;
    Open3D odometry where the recording has none; ``refine_poses``: the given poses' motion refined
    by that odometry). Returns a summary dict."""
    out_s = str(out)
    seq = None
    if refine_poses and not temporal:
        raise RgbdError("--refine-poses refines the poses --temporal warps with; add --temporal")
    if temporal:
        from .temporal import TemporalRepairer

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
                from .io import get_format

                writer.fmt = get_format(f"uint16_scale{1.0 / rec.units:g}")
            if scale == 1 and f.rgb.shape[:2] != f.depth.shape:
                raise RgbdError(f"{rec.path}: depth is {f.depth.shape[1]}x{f.depth.shape[0]} but colour "
                                f"{f.rgb.shape[1]}x{f.rgb.shape[0]}; record the depth registered to the colour "
                                "(e.g. aligned_depth_to_color) or give --scale when the colour is larger")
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
            if progress:
                print(f"\rframe {n}", end="", file=sys.stderr, flush=True)
            if limit is not None and n >= limit:
                break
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
        if progress:
            print(file=sys.stderr)
    if n == 0:
        raise RgbdError(f"{rec.path}: no frame with both depth and colour (paired within "
                        f"{PAIR_MIN_DT * 1000:.0f} ms); check the topics (--depth-topic, --rgb-topic)")
    return {"frames": n, "skipped": rec.skipped, "out": str(out), "kind": rec.kind, "backend": rec.backend,
            "temporal": None if seq is None else dict(seq.stats)}


def camera_kind_of(rec: Recording, camera: str | None = None) -> str | None:
    """The camera kind (:class:`rgbd_repair.cameras.Camera` ``kind``) of a recording: the
    ``--camera`` preset's, else TUM's and 7-Scenes' own (structured light), else None."""
    from .cameras import get_camera

    if camera:
        return get_camera(camera).kind or None
    return "structured_light" if rec.kind in ("tum", "7scenes") else None


def run_repair_command(args) -> int:
    """``rgbd-repair repair --input RECORDING --out OUTPUT`` (the command line's recording mode)."""
    for opt in ("rgb", "depth", "rgb_dir", "depth_dir", "out_dir", "associations"):
        if getattr(args, opt, None):
            raise RgbdError(f"--input reads the colour and depth from the recording; drop --{opt.replace('_', '-')}")
    if not args.out:
        raise RgbdError("give --out: a bag of the input's kind (ROS 1 *.bag; ROS 2 folder, *.db3 or *.mcap; "
                        "RealSense *.db3) or a folder ending in / for 16-bit PNGs")
    rec = open_recording(args.input, args.depth_topic, args.rgb_topic, args.info_topic, camera=args.camera,
                         depth_format=args.depth_format)
    if rec.kind in ("ros1", "ros2", "realsense"):
        require("pyrealsense2" if rec.kind == "realsense" else "rosbags")
    from .repairer import Repairer

    conf = {"confidence": True} if getattr(args, "save_confidence", None) else {}  # any value: on, written beside
    rep = Repairer.from_pretrained(args.weights, backend=args.backend, **conf,
                                   outliers="drop" if getattr(args, "drop_outliers", False) else "keep",
                                   camera_kind=camera_kind_of(rec, args.camera),
                                   **({"max_error": args.max_error} if getattr(args, "max_error", None) else {}))
    import time

    t0 = time.time()
    info = repair_recording(rec, args.out, rep, scale=args.scale or 1, grid=args.lr_grid,
                            keep_measured=args.keep_measured, rerun=args.rerun, progress=not args.quiet,
                            temporal=args.temporal, refine_poses=getattr(args, "refine_poses", False))
    dt = time.time() - t0
    extra = f", {info['skipped']} depth frames without a colour frame skipped" if info["skipped"] else ""
    if info["temporal"]:
        t = info["temporal"]
        extra += (f", temporal: {100 * t['smoothed_px'] / max(t['filled_px'], 1):.0f} % of the fills smoothed with the "
                  f"history" + (f", {t['restarts']} restarts" if t["restarts"] else "")
                  + (f", the odometry kept the given motion at {t['refine_failed']} frames"
                     if t["refine_failed"] else ""))
    via = f" via {info['backend']}" if info.get("backend") else ""
    print(f"wrote {info['frames']} repaired frames of {rec.kind}{via} {args.input} to {args.out} "
          f"({info['frames'] / max(dt, 1e-9):.2f} frames/s{extra})" + (f"; Rerun log {args.rerun}" if args.rerun else ""))
    return 0
