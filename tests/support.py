"""Helpers the tests share: the shared frames' folder, the command line in a subprocess, one-line
errors, and recordings built with the real libraries' writers (rosbags) from rendered frames."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rgbd_repair.core.geometry import Intrinsics

ROOT = Path(__file__).resolve().parents[1]  # the repository


SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def shared_data_or_skip() -> Path:
    if not (SHARED_DATA / "index.csv").is_file():
        pytest.skip(f"shared RGB-D frames not found at {SHARED_DATA} (data tests need ../shared/data)")
    return SHARED_DATA


def run(*args, cwd=None):
    """The command line's ``main`` in this process, as ``rgbd-repair ARGS`` runs it (exit status,
    stdout, stderr): the same parser, library and messages without a second PyTorch start-up. What
    a real process shows beyond that (a C++ library writing to the terminal, a signal, start-up
    imports) is :func:`run_subprocess`'s."""
    import contextlib
    import io
    import os
    import signal

    import torch

    from rgbd_repair.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    threads, here, term = torch.get_num_threads(), os.getcwd(), signal.getsignal(signal.SIGTERM)
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main([str(a) for a in args])
            except SystemExit as e:  # --help, --version, argparse's usage errors
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    finally:  # what a command may change for its process: not for the next test's
        os.chdir(here)
        torch.set_num_threads(threads)
        signal.signal(signal.SIGTERM, term)
    return rc, out.getvalue(), err.getvalue()


def run_subprocess(*args, cwd=None):
    """The command line in a process of its own, as a user runs it."""
    p = subprocess.run([sys.executable, "-m", "rgbd_repair.cli", *map(str, args)], capture_output=True, text=True,
                       cwd=cwd, timeout=300)
    return p.returncode, p.stdout, p.stderr


def assert_one_line_error(rc, err, pattern):
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    assert pattern in lines[0], lines[0]


W, H, N = 64, 48, 4  # the recordings' rendered frames
STAMP0 = 1_700_000_000.0


def _stamp(ts, t):
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))


def _header(ts, t, frame_id, ros1):
    Header = ts.types["std_msgs/msg/Header"]
    return Header(seq=0, stamp=_stamp(ts, t), frame_id=frame_id) if ros1 else Header(stamp=_stamp(ts, t), frame_id=frame_id)


def _image(ts, t, arr, encoding, frame_id, ros1):
    Image = ts.types["sensor_msgs/msg/Image"]
    h, w = arr.shape[:2]
    data = np.frombuffer(np.ascontiguousarray(arr).tobytes(), np.uint8)
    return Image(header=_header(ts, t, frame_id, ros1), height=h, width=w, encoding=encoding, is_bigendian=0,
                 step=data.size // h, data=data)


def _info(ts, t, K: Intrinsics, w, h, frame_id, ros1):
    Info = ts.types["sensor_msgs/msg/CameraInfo"]
    RoI = ts.types["sensor_msgs/msg/RegionOfInterest"]
    k = np.array([K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1], np.float64)
    p = np.array([K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1, 0], np.float64)
    kw = dict(header=_header(ts, t, frame_id, ros1), height=h, width=w, distortion_model="plumb_bob",
              binning_x=0, binning_y=0, roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    kw.update(dict(zip(names, (np.zeros(5), k, np.eye(3).reshape(-1), p))))
    return Info(**kw)


def write_ros_bag(path: Path, frames, storage: str, encoding: str = "16UC1", extra_depth: bool = False,
                  colour_offset: float = 0.004, damage_at: int | None = None):
    """A camera driver's bag: /camera/depth/image_raw (16UC1 mm or 32FC1 m), /camera/color/image_raw
    (rgb8; stamped colour_offset s after the depth), both CameraInfo topics, a /chatter topic; with
    extra_depth a second depth topic (so the choice needs --depth-topic); damage_at: that frame's depth
    message holds half its pixel bytes (a damaged recording)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with writer:
        img, info, s = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "std_msgs/msg/String"
        c = {t: writer.add_connection(t, m, typestore=ts) for t, m in (
            ("/camera/depth/image_raw", img), ("/camera/depth/camera_info", info), ("/camera/color/image_raw", img),
            ("/camera/color/camera_info", info), ("/chatter", s))}
        if extra_depth:
            c["/camera/ir_depth/image_raw"] = writer.add_connection("/camera/ir_depth/image_raw", img, typestore=ts)
        String = ts.types[s]
        for i, (rgb, depth, K) in enumerate(frames):
            t = STAMP0 + i / 30.0
            ns = int(round(t * 1e9))
            d = np.rint(depth * 1000).astype("<u2") if encoding == "16UC1" else \
                np.where(depth > 0, depth, np.nan).astype("<f4")
            dmsg = _image(ts, t, d, encoding, "depth", ros1)
            if i == damage_at:
                dmsg.data = dmsg.data[: dmsg.data.size // 2]
            for topic, msg, tt in (("/camera/depth/camera_info", _info(ts, t, K, depth.shape[1], depth.shape[0], "depth", ros1), t),
                                   ("/camera/depth/image_raw", dmsg, t),
                                   ("/camera/color/camera_info", _info(ts, t, K, depth.shape[1], depth.shape[0], "color", ros1), t),
                                   ("/camera/color/image_raw", _image(ts, t + colour_offset, rgb, "rgb8", "color", ros1),
                                    t + colour_offset),
                                   ("/chatter", String(data=f"hello {i}"), t)):
                writer.write(c[topic], int(round(tt * 1e9)), ser(msg, type(msg).__msgtype__))
            if extra_depth:
                writer.write(c["/camera/ir_depth/image_raw"], ns,
                             ser(_image(ts, t, d, encoding, "ir", ros1), img))
    return path


def read_bag(path: Path):
    """{topic: [deserialised messages]} through rosbags' own reader."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype))
    return out


def _tum_folder(root: Path, frames, with_assoc: bool = True):
    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    lines, traj = [], ["# timestamp tx ty tz qx qy qz qw"]
    for i, (rgb, depth, _) in enumerate(frames):
        t = STAMP0 + i / 30.0
        write_rgb(root / "rgb" / f"{t:.6f}.png", rgb)
        write_depth(root / "depth" / f"{t:.6f}.png", depth, "uint16_tum_5000")
        lines.append(f"{t:.6f} rgb/{t:.6f}.png {t:.6f} depth/{t:.6f}.png")
        # a trajectory sample 5 ms off each frame (qz: a small turn about z), and one far from every frame
        a = 0.1 * i
        traj.append(f"{t + 0.005:.6f} {0.1 * i} 0 0 0 0 {np.sin(a / 2):.9f} {np.cos(a / 2):.9f}")
    traj.append(f"{STAMP0 + 100:.6f} 9 9 9 0 0 0 1")
    if with_assoc:
        (root / "associations.txt").write_text("\n".join(lines) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(traj) + "\n")
    return root


def assert_error_line(rc, err, pattern):
    """Exit 2 and one ``error:`` line naming ``pattern`` among stderr's lines (progress lines aside)."""
    assert rc == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and not ln.startswith("\r")]
    lines = [ln for ln in lines if ln.startswith("error: ") or "Traceback" in ln or "Error" in ln]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert pattern in lines[0], lines[0]


def free_port() -> int:
    """A TCP port on the loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
