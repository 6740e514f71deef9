"""ROS 1 and ROS 2 bags through rosbags: topics, images and camera info."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np

from ...core.cameras import get_camera
from ...core.errors import RgbdError
from ...core.extras import require
from ...core.geometry import INTRINSICS_PRESETS, Intrinsics
from ...io.depth import DepthFormat
from .frame import (
    COLOUR_ENCODINGS,
    DEPTH_ENCODINGS,
    PAIR_MIN_DT,
    RS_DEPTH_UNITS,
    RecordedFrame,
    RecordingState,
    _bag_storage,
    _fit_intrinsics,
    _reason,
)
from .poses import quaternion_to_matrix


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


def _choose_topics(reader, rec: RecordingState, use_info: bool = True):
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


def _bag_events(rec: RecordingState, copy: bool = False, use_info: bool = True):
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


def _transform_matrix(msg) -> np.ndarray:
    T = np.eye(4)
    r, t = msg.rotation, msg.translation
    T[:3, :3] = quaternion_to_matrix(r.x, r.y, r.z, r.w)
    T[:3, 3] = (t.x, t.y, t.z)
    return T


_RS_DEPTH_TOPIC = re.compile(r"^/device_0/sensor_\d+/Depth_0/image/data$")


def bag_depth_count(rec: RecordingState) -> int | None:
    """The depth messages of a bag (the chosen depth topic), or of a RealSense recording's depth stream."""
    with _any_reader(rec.path) as reader:
        if rec.kind == "realsense":
            conns = [c for c in reader.connections if _RS_DEPTH_TOPIC.match(c.topic)]
        else:
            conns = _choose_topics(reader, rec)[0]
        return sum(c.msgcount for c in conns) or None
