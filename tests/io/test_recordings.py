"""Recordings and sequences, end to end: small bags built from rendered frames with the real
libraries' writers (the RealSense SDK's recorder of a software device; rosbags' ROS 1, ROS 2
sqlite3 and MCAP writers; a ROS 1 bag in the SDK's topic layout), read back through the same
code and command line a user runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rgbd_repair.core.geometry import Intrinsics
from tests.support import STAMP0, H, N, W, _image, _info, _tum_folder, assert_error_line, read_bag, run, write_ros_bag  # noqa: F401

pytest.importorskip("rosbags", reason="the 'recordings' extra (rosbags) is not installed")



def _depth_of(msg):
    from rgbd_repair.io.recordings.bags import image_to_array

    return image_to_array(msg)


# ----------------------------------------------------------------------------- ROS bags


@pytest.mark.parametrize("storage,encoding,name", [("ros1", "16UC1", "in.bag"), ("sqlite3", "16UC1", "in"),
                                                   ("mcap", "32FC1", "in"), ("sqlite3", "32FC1", "in")])
def test_ros_bag_repair_writes_a_bag_of_the_same_kind(tmp_path, frames, weights, storage, encoding, name, cli):
    bag = write_ros_bag(tmp_path / name, frames, storage, encoding)
    out = tmp_path / ("out.bag" if storage == "ros1" else "out")
    rc, stdout, err = (run if storage == "ros1" else cli)("repair", "--input", bag, "--out", out, "--weights", weights, "--quiet")
    assert rc == 0, err
    assert f"wrote {N} repaired frames" in stdout
    got, src = read_bag(out), read_bag(bag)
    for topic, msgs in src.items():  # every input message copied
        assert len(got[topic]) == len(msgs), topic
    rep = got["/camera/depth/image_raw_repaired"]
    assert len(rep) == N
    for i, (msg, (rgb, depth, _)) in enumerate(zip(rep, frames)):
        assert msg.encoding == encoding and (msg.width, msg.height) == (W, H)
        assert msg.header.stamp.sec == int(STAMP0)
        d = _depth_of(msg)
        if encoding == "16UC1":
            raw = np.rint(depth * 1000).astype(np.uint16)
            assert d.dtype == np.uint16 and np.array_equal(d[raw > 0], raw[raw > 0])  # measured pixels kept (mm)
            assert (d > 0).all()
        else:
            assert d.dtype == np.float32 and np.allclose(d[depth > 0], depth[depth > 0])  # metres
            assert np.isfinite(d).all() and (d > 0).all()


def test_the_confidence_rides_along_in_the_bag_the_folder_and_the_rerun_log(tmp_path, frames, cli):
    """--save-confidence with --input (the shipped set's error head): the expected error of each
    fill on <depth topic>_error (32FC1 metres, 0 at measured pixels), error/NAME.png in a folder."""
    from rgbd_repair.io.depth import read_depth

    bag = write_ros_bag(tmp_path / "in", frames, "mcap")
    out = tmp_path / "out.mcap"
    rc, _, err = cli("repair", "--input", bag, "--out", out, "--weights", "default", "--save-confidence", "on", "--quiet")
    assert rc == 0, err
    got = read_bag(out)
    errs, reps = got["/camera/depth/image_raw_error"], got["/camera/depth/image_raw_repaired"]
    assert len(errs) == len(reps) == N
    for e_msg, (_, depth, _) in zip(errs, frames):
        e = _depth_of(e_msg)
        assert e_msg.encoding == "32FC1" and e.shape == depth.shape
        assert (e[depth > 0] == 0).all() and (e[depth <= 0] > 0).all() and (e < 5).all()
    rc, _, err = cli("repair", "--input", bag, "--out", f"{tmp_path / 'pngs'}/", "--weights", "default",
                     "--save-confidence", "on", "--quiet")
    assert rc == 0, err
    maps = sorted((tmp_path / "pngs" / "error").glob("*.png"))
    assert len(maps) == N
    e0 = read_depth(maps[0], "uint16_mm")
    assert (e0[frames[0][1] > 0] == 0).all() and (e0[frames[0][1] <= 0] > 0).any()


def test_ros_bag_frames_api_pairs_by_stamp(tmp_path, frames):
    from rgbd_repair.io.recordings.open import open_recording

    bag = write_ros_bag(tmp_path / "b", frames, "sqlite3")
    rec = open_recording(bag)
    assert (rec.kind, rec.storage) == ("ros2", "sqlite3")
    got = list(rec)
    assert len(got) == N
    for i, f in enumerate(got):
        assert f.rgb.dtype == np.uint8 and f.rgb.shape == (H, W, 3) and np.array_equal(f.rgb, frames[i][0])
        assert f.depth.dtype == np.float32 and np.allclose(f.depth, frames[i][1], atol=6e-4)
        assert abs(f.timestamp - (STAMP0 + i / 30.0)) < 1e-6 and f.pose is None
        assert f.intrinsics.fx == pytest.approx(frames[i][2].fx)


def test_bag_told_by_content_not_extension(tmp_path, frames):
    from rgbd_repair.io.recordings.open import detect_kind

    bag = write_ros_bag(tmp_path / "x.bag", frames[:2], "ros1")
    renamed = tmp_path / "recording.dat"
    bag.rename(renamed)
    assert detect_kind(renamed) == ("ros1", "ros1")
    m = write_ros_bag(tmp_path / "m", frames[:2], "mcap")
    f = next(m.glob("*.mcap"))
    odd = tmp_path / "capture.bin"
    f.rename(odd)
    assert detect_kind(odd) == ("ros2", "mcap")
    from rgbd_repair.io.recordings.open import open_recording

    assert len(list(open_recording(odd))) == 2 and len(list(open_recording(renamed))) == 2


def test_several_depth_topics_need_a_choice(tmp_path, frames, weights, cli):
    bag = write_ros_bag(tmp_path / "b.bag", frames[:2], "ros1", extra_depth=True)
    rc, _, err = cli("repair", "--input", bag, "--out", tmp_path / "o.bag", "--weights", weights, "--quiet")
    assert_error_line(rc, err, "--depth-topic")
    rc, out, err = cli("repair", "--input", bag, "--out", tmp_path / "o.bag", "--weights", weights, "--quiet",
                       "--depth-topic", "/camera/ir_depth/image_raw")
    assert rc == 0, err
    assert len(read_bag(tmp_path / "o.bag")["/camera/ir_depth/image_raw_repaired"]) == 2


def test_png_folder_output_and_truncated_bag(tmp_path, frames, weights, cli):
    bag = write_ros_bag(tmp_path / "b", frames, "sqlite3")
    rc, out, err = cli("repair", "--input", bag, "--out", f"{tmp_path / 'pngs'}/", "--weights", weights, "--quiet")
    assert rc == 0, err
    from rgbd_repair.io.depth import read_depth_raw

    pngs = sorted((tmp_path / "pngs" / "depth").glob("*.png"))
    assert len(pngs) == N and read_depth_raw(pngs[0]).dtype == np.uint16
    assert (tmp_path / "pngs" / "associations.txt").read_text().count("\n") == N
    # a truncated copy (the end of the database cut off): one line, exit 2
    db = next(bag.glob("*.db3"))
    cut = tmp_path / "cut.db3"
    cut.write_bytes(db.read_bytes()[: int(db.stat().st_size * 0.6)])
    rc, out, err = cli("repair", "--input", cut, "--out", f"{tmp_path / 'cut_pngs'}/", "--weights", weights, "--quiet")
    assert_error_line(rc, err, "truncated or damaged")
    # a bag damaged in its third frame: the two frames before the fault are written (a bag closed with them)
    bad = write_ros_bag(tmp_path / "bad.bag", frames, "ros1", damage_at=2)
    for out in (f"{tmp_path / 'bad_pngs'}/", tmp_path / "bad_out.bag"):
        rc, _, err = cli("repair", "--input", bad, "--out", out, "--weights", weights, "--quiet")
        assert_error_line(rc, err, "the 2 frames before it were written")
    assert len(list((tmp_path / "bad_pngs" / "depth").glob("*.png"))) == 2
    assert len(read_bag(tmp_path / "bad_out.bag")["/camera/depth/image_raw_repaired"]) == 2
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 100)
    rc, _, err = cli("repair", "--input", junk, "--out", tmp_path / "j.bag", "--weights", weights, "--quiet")
    assert_error_line(rc, err, "not a readable bag")


# ----------------------------------------------------------------------------- RealSense


def _rs_layout_ros1_bag(path: Path, frames, colour_shift_px: float = 2.0):
    """A RealSense recording as SDKs before 2.55 wrote it (ROS 1 .bag in the SDK's topic layout):
    /device_0/sensor_0/Depth_0/image/data (mono16), .../info/camera_info, the Depth Units option,
    /device_0/sensor_1/Color_0/image/data (rgb8) and its camera_info; the colour camera's principal
    point colour_shift_px to the right of the depth camera's (so depth needs aligning)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    ser = ts.serialize_ros1
    F32, U32 = ts.types["std_msgs/msg/Float32"], ts.types["std_msgs/msg/UInt32"]
    Tr, V3, Q = (ts.types[f"geometry_msgs/msg/{n}"] for n in ("Transform", "Vector3", "Quaternion"))
    d0, c0 = "/device_0/sensor_0/Depth_0", "/device_0/sensor_1/Color_0"
    with Writer(path) as w:
        c = {t: w.add_connection(t, m, typestore=ts) for t, m in (
            ("/file_version", "std_msgs/msg/UInt32"), ("/device_0/sensor_0/option/Depth Units/value", "std_msgs/msg/Float32"),
            (f"{d0}/info/camera_info", "sensor_msgs/msg/CameraInfo"), (f"{c0}/info/camera_info", "sensor_msgs/msg/CameraInfo"),
            (f"{d0}/tf/0", "geometry_msgs/msg/Transform"), (f"{c0}/tf/0", "geometry_msgs/msg/Transform"),
            (f"{d0}/image/data", "sensor_msgs/msg/Image"), (f"{c0}/image/data", "sensor_msgs/msg/Image"))}
        K = frames[0][2]
        Kc = Intrinsics(K.fx, K.fy, K.cx + colour_shift_px, K.cy, W, H)
        t0 = int(STAMP0 * 1e9)
        ident = Tr(translation=V3(x=0.0, y=0.0, z=0.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))
        for topic, msg in (("/file_version", U32(data=2)), ("/device_0/sensor_0/option/Depth Units/value", F32(data=0.001)),
                           (f"{d0}/info/camera_info", _info(ts, STAMP0, K, W, H, "depth", True)),
                           (f"{c0}/info/camera_info", _info(ts, STAMP0, Kc, W, H, "color", True)),
                           (f"{d0}/tf/0", ident), (f"{c0}/tf/0", ident)):
            w.write(c[topic], t0, ser(msg, type(msg).__msgtype__))
        for i, (rgb, depth, _) in enumerate(frames):
            t = STAMP0 + i / 30.0
            w.write(c[f"{d0}/image/data"], int(t * 1e9),
                    ser(_image(ts, t, np.rint(depth * 1000).astype("<u2"), "mono16", "depth", True), "sensor_msgs/msg/Image"))
            w.write(c[f"{c0}/image/data"], int(t * 1e9),
                    ser(_image(ts, t, rgb, "rgb8", "color", True), "sensor_msgs/msg/Image"))
    return path


def test_realsense_sdk_recording_plays_back_aligned(tmp_path, frames, weights, cli):
    pytest.importorskip("pyrealsense2", reason="the 'recordings' extra (pyrealsense2) is not installed")
    from rgbd_repair.io.recordings.open import open_recording
    from rgbd_repair.io.recordings.realsense import RealSenseWriter

    K = frames[0][2]
    Kc = Intrinsics(K.fx, K.fy, K.cx + 2.0, K.cy, W, H)
    path = tmp_path / "cam.db3"
    wr = RealSenseWriter(path, Kc, depth_intrinsics=K)  # the SDK's recorder of a software device
    for i, (rgb, depth, _) in enumerate(frames):
        wr.write(rgb, depth, 10.0 + i / 30.0)
    wr.close()
    rec = open_recording(path)
    assert rec.kind == "realsense"
    got = list(rec)
    assert rec.backend == "pyrealsense2"
    assert N - 1 <= len(got) <= N  # the SDK's playback may drop the first frame
    first = N - len(got)
    for f in got:
        i = first + f.index
        rgb, depth, _ = frames[i]
        assert np.array_equal(f.rgb, rgb)
        assert f.intrinsics.cx == pytest.approx(Kc.cx) and f.depth.dtype == np.float32
        # aligned to the colour: 2 px to the right, in metres
        ref, a = depth[:, 4:-4], f.depth[:, 6:-2]
        both = (ref > 0) & (a > 0)
        assert both.mean() > 0.6 and np.median(np.abs(ref[both] - a[both])) < 2e-3
    # CLI: a RealSense recording out (read back by the SDK), and 16-bit PNGs
    rc, out, err = cli("repair", "--input", path, "--out", tmp_path / "rep.db3", "--weights", weights, "--quiet")
    assert rc == 0, err
    back = list(open_recording(tmp_path / "rep.db3"))
    assert len(back) >= len(got) - 1 and all((f.depth > 0).all() for f in back)
    rc, out, err = cli("repair", "--input", path, "--out", f"{tmp_path / 'pngs'}/", "--weights", weights, "--quiet")
    assert rc == 0, err
    assert len(list((tmp_path / "pngs" / "depth").glob("*.png"))) == len(got)
    rc, _, err = cli("repair", "--input", path, "--out", tmp_path / "rep.bag", "--weights", weights, "--quiet")
    assert_error_line(rc, err, ".db3")


def test_realsense_playback_waits_for_a_slow_reader(tmp_path, frames):
    """A reader slower than the recording's frame rate (a repair a frame) still gets every frame:
    the playback runs at the reader's pace, not the recording's (before, now and then it ran in
    real time and the frames not yet read were dropped, leaving none)."""
    pytest.importorskip("pyrealsense2", reason="the 'recordings' extra (pyrealsense2) is not installed")
    import time

    from rgbd_repair.io.recordings.open import open_recording
    from rgbd_repair.io.recordings.realsense import RealSenseWriter

    K = frames[0][2]
    path = tmp_path / "cam.db3"
    wr = RealSenseWriter(path, K)
    for i, (rgb, depth, _) in enumerate(frames):
        wr.write(rgb, depth, 10.0 + i / 30.0)
    wr.close()
    for _ in range(2):
        got = []
        for f in open_recording(path):
            got.append(f.meta["frame_number"])
            time.sleep(0.2)  # six frame periods at 30 fps
        assert len(got) >= N - 1 and got == list(range(got[0], got[0] + len(got))), got


def test_old_realsense_bag_in_the_sdk_layout(tmp_path, frames, weights, cli):
    pytest.importorskip("pyrealsense2", reason="the 'recordings' extra (pyrealsense2) is not installed")
    from rgbd_repair.io.recordings.open import open_recording

    path = _rs_layout_ros1_bag(tmp_path / "old.bag", frames)
    rec = open_recording(path)
    assert (rec.kind, rec.storage) == ("realsense", "ros1")
    got = list(rec)
    assert len(got) == N and rec.backend in ("pyrealsense2", "rosbags")
    for f, (rgb, depth, K) in zip(got, frames):
        assert np.array_equal(f.rgb, rgb) and f.intrinsics.cx == pytest.approx(K.cx + 2.0)
        ref, a = depth[:, 4:-4], f.depth[:, 6:-2]
        both = (ref > 0) & (a > 0)
        assert both.mean() > 0.6 and np.abs(ref[both] - a[both]).max() < 1e-6
    rc, out, err = cli("repair", "--input", path, "--out", f"{tmp_path / 'pngs'}/", "--weights", weights, "--quiet")
    assert rc == 0, err
    assert f"wrote {N} repaired frames of realsense" in out


# ----------------------------------------------------------------------------- folders with poses


def test_tum_and_7scenes_folders_with_poses(tmp_path, frames, weights, cli):
    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb
    from rgbd_repair.io.recordings.open import open_recording

    for assoc in (True, False):
        root = _tum_folder(tmp_path / f"tum{assoc}", frames, assoc)
        rec = open_recording(root)
        got = list(rec)
        assert rec.kind == "tum" and len(got) == N
        for i, f in enumerate(got):
            assert f.pose is not None and f.pose[0, 3] == pytest.approx(0.1 * i)
            a = 0.1 * i
            assert f.pose[:3, :3] == pytest.approx(np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0],
                                                             [0, 0, 1]]), abs=1e-6)
            assert np.allclose(f.depth, frames[i][1], atol=2e-4)
            assert f.intrinsics.fx == pytest.approx(517.3 * W / 640)  # TUM's calibration, scaled to the frame
    seven = tmp_path / "7s"
    seven.mkdir()
    for i, (rgb, depth, _) in enumerate(frames):
        write_rgb(seven / f"frame-{i:06d}.color.png", rgb)
        write_depth(seven / f"frame-{i:06d}.depth.png", depth, "uint16_mm")
        T = np.eye(4)
        T[2, 3] = 0.05 * i
        np.savetxt(seven / f"frame-{i:06d}.pose.txt", T)
    got = list(open_recording(seven))
    assert len(got) == N and all(f.pose[2, 3] == pytest.approx(0.05 * i) for i, f in enumerate(got))
    # repaired into a folder that reads back as a TUM folder with its poses and depth format
    rc, out, err = cli("repair", "--input", tmp_path / "tumTrue", "--out", f"{tmp_path / 'rep'}/", "--weights", weights,
                       "--quiet")
    assert rc == 0, err
    back = list(open_recording(tmp_path / "rep"))
    assert len(back) == N and back[2].pose[0, 3] == pytest.approx(0.2, abs=1e-5) and all((f.depth > 0).all() for f in back)
    rc, _, err = cli("repair", "--input", seven, "--out", tmp_path / "x.bag", "--weights", weights, "--quiet")
    assert_error_line(rc, err, "end --out with /")


def test_temporal_repair_of_a_sequence_with_poses(tmp_path, frames, weights, cli):
    """Temporal repair, the default on a TUM folder (its poses): the fills are smoothed with the
    re-projected history, measured pixels are the input's, --no-temporal repairs each frame alone,
    and --temporal on a frame or folder without a sequence is one clear line."""
    from rgbd_repair.io.recordings.open import open_recording

    root = _tum_folder(tmp_path / "tum", frames, True)
    rc, out, err = cli("repair", "--input", root, "--out", f"{tmp_path / 'rep'}/", "--weights", weights, "--quiet")
    assert rc == 0, err
    assert "temporal:" in out and "% of the fills smoothed" in out
    rc, out1, err = cli("repair", "--input", root, "--out", f"{tmp_path / 'alone'}/", "--weights", weights,
                        "--no-temporal", "--quiet")
    assert rc == 0 and "temporal:" not in out1, err
    back = list(open_recording(tmp_path / "rep"))
    assert len(back) == N
    for f, (_, raw, _) in zip(back, frames):
        assert (f.depth > 0).all()
        np.testing.assert_allclose(f.depth[raw > 0], raw[raw > 0], atol=2e-4)  # 16-bit mm on disk
    # --max-error with the shipped set's error head: uncertain fills stay holes, measured pixels stay
    rc, out, err = cli("repair", "--input", root, "--out", f"{tmp_path / 'bounded'}/", "--weights", "default",
                       "--temporal", "--max-error", "0.02", "--quiet")
    assert rc == 0, err
    back = list(open_recording(tmp_path / "bounded"))
    for f, (_, raw, _) in zip(back, frames):
        np.testing.assert_allclose(f.depth[raw > 0], raw[raw > 0], atol=2e-4)
    assert any((f.depth == 0).any() for f in back)  # some fill had a 90 % bound above 2 cm
    rc, _, err = cli("repair", "--rgb", tmp_path / "a.png", "--depth", tmp_path / "b.png", "--out", tmp_path / "c.png",
                     "--temporal")
    assert_error_line(rc, err, "--temporal needs a sequence")
    # --refine-poses: the TUM poses refined by Open3D odometry; with --no-temporal one clear line
    rc, out, err = cli("repair", "--input", root, "--out", f"{tmp_path / 'refined'}/", "--weights", weights,
                       "--temporal", "--refine-poses", "--quiet")
    assert rc == 0, err
    assert "% of the fills smoothed" in out and len(list(open_recording(tmp_path / "refined"))) == N
    rc, _, err = cli("repair", "--input", root, "--out", f"{tmp_path / 'r2'}/", "--weights", weights, "--refine-poses",
                     "--no-temporal")
    assert_error_line(rc, err, "drop --no-temporal")
    assert not (tmp_path / "r2").exists()


def test_realsense_recording_without_extrinsics(tmp_path, frames, weights, cli):
    """A software device's recording with no depth-to-colour extrinsics (tools that write .db3 files
    from frames make them): read as registered where the sizes and intrinsics agree, else one line."""
    pytest.importorskip("pyrealsense2", reason="the 'recordings' extra (pyrealsense2) is not installed")
    from rgbd_repair.io.recordings.open import open_recording
    from rgbd_repair.io.recordings.realsense import RealSenseWriter

    K = frames[0][2]
    path = tmp_path / "registered.db3"
    wr = RealSenseWriter(path, K, extrinsics=False)
    for i, (rgb, depth, _) in enumerate(frames):
        wr.write(rgb, depth, 10.0 + i / 30.0)
    wr.close()
    got = list(open_recording(path))
    assert N - 1 <= len(got) <= N and got
    first = N - len(got)
    for f in got:
        np.testing.assert_allclose(f.depth, np.rint(frames[first + f.index][1] * 1000) / 1000, atol=1e-6)
    rc, _, err = cli("repair", "--input", path, "--out", f"{tmp_path / 'pngs'}/", "--weights", weights, "--quiet")
    assert rc == 0, err
    other = tmp_path / "unregistered.db3"
    wr = RealSenseWriter(other, Intrinsics(K.fx, K.fy, K.cx + 2.0, K.cy, W, H), depth_intrinsics=K, extrinsics=False)
    for i, (rgb, depth, _) in enumerate(frames):
        wr.write(rgb, depth, 10.0 + i / 30.0)
    wr.close()
    rc, _, err = cli("repair", "--input", other, "--out", f"{tmp_path / 'pngs2'}/", "--weights", weights, "--quiet")
    assert_error_line(rc, err, "no depth-to-colour extrinsics")
