"""RealSense recordings: the SDK's playback with its alignment, the SDK layout read with rosbags, and the SDK's recorder."""

from __future__ import annotations

import gc
import os
import re
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ...core.errors import RgbdError
from ...core.extras import require
from ...core.geometry import Intrinsics
from .bags import (
    _any_reader,
    _bag_events,
    _first_message,
    _msg_intrinsics,
    _transform_matrix,
    depth_from_metres,
)
from .frame import PAIR_MIN_DT, RS_DEPTH_UNITS, RecordedFrame, RecordingState, _reason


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


_RS_TOPIC = re.compile(r"^/device_0/sensor_\d+/(Depth|Color)_0/(image/data|info/camera_info|image/camera_info|tf/\w+)$")


_RS_UNITS = re.compile(r"^/device_0/sensor_\d+/option/Depth[ _]Units/value$")


def _realsense_frames(rec: RecordingState) -> Iterator[RecordedFrame]:
    """The SDK's playback where it opens the file, else the SDK's topic layout through rosbags."""
    rs = require("pyrealsense2")
    try:
        # the SDK's non-real-time playback now and then delivers no frame at all from a file it plays
        # back in full the next time (librealsense#10312): a second try before the file counts as empty
        for _ in range(2):
            it = _realsense_sdk_frames(rec, rs)
            first = next(it, None)
            if first is not None:
                break
            it.close()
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

        return cv2.cvtColor(np.asarray(a).reshape(a.shape[0], -1, 2), cv2.COLOR_YUV2RGB_YUYV)
    raise RgbdError(f"colour format {fmt} is not supported; record rgb8, bgr8, rgba8, bgra8 or yuyv")


def _realsense_sdk_frames(rec: RecordingState, rs) -> Iterator[RecordedFrame]:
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
        di = dprof.get_intrinsics()
        same = (di.width, di.height, di.fx, di.fy, di.ppx, di.ppy) == (ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
        try:
            ex = dprof.get_extrinsics_to(streams[rs.stream.color])
        except RuntimeError:  # a software device's recording may carry none ("Requested extrinsics are not available!")
            if not same:
                raise RgbdError(f"{rec.path}: the recording has no depth-to-colour extrinsics and its depth "
                                f"({di.width}x{di.height}, fx {di.fx:g}) is not registered to the colour ({ci.width}x"
                                f"{ci.height}, fx {ci.fx:g}); record with the extrinsics (the SDK's recorder of the "
                                "camera) or align the depth to the colour first") from None
            ex = None  # the same size and intrinsics: read as registered
        registered = same and (ex is None or (np.allclose(ex.rotation, np.eye(3).reshape(-1))
                                              and np.allclose(ex.translation, 0)))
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
            ok, fs = pipe.try_wait_for_frames(250)
            if not ok:  # the end, or a busy machine: before the first frame give it 20 s
                stopped = playback.current_status() == rs.playback_status.stopped
                if (stopped and (seen or misses >= 24)) or misses >= 80:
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


def _realsense_bag_frames(rec: RecordingState) -> Iterator[RecordedFrame]:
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
                 depth_shape: tuple[int, int] | None = None, colour_shape: tuple[int, int] | None = None,
                 extrinsics: bool = True):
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
        if extrinsics:  # False: a recording without them, as tools that write .db3 files from frames make
            self.dp.register_extrinsics_to(self.cp, ex)
        self.dev.create_matcher(rs.matchers.default)
        self.recorder = rs.recorder(str(self.tmp), self.dev)
        self.ds.open(self.dp)
        self.cs.open(self.cp)
        self.ds.start(lambda f: None)
        self.cs.start(lambda f: None)
        self.count = 0
        self.closed = self.aborted = False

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
        gc.collect()
        if self.aborted:
            self.tmp.unlink(missing_ok=True)
        else:
            os.replace(self.tmp, self.path)

    def abort(self) -> None:
        """Stopped by the user (Ctrl-C, SIGTERM): no output at all, the temporary recording removed."""
        self.aborted = True
        self.close()
