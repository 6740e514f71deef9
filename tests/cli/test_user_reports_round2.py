"""What a new user hit in round 2 (issue 47) that the other tests do not hold: outputs checked
before any work, third-party noise kept off the terminal, progress with totals, messages."""

import numpy as np
import pytest

from rgbd_repair.io.depth import write_depth
from tests.support import N, _tum_folder, assert_one_line_error, run, run_subprocess


def test_single_frame_outputs_are_checked_before_the_work(frame_files, tmp_path, cli, monkeypatch):
    import rgbd_repair.pipeline.options as options

    def no_work(*a, **k):
        raise AssertionError("the weights loaded before the output was checked")

    monkeypatch.setattr(options, "build_repairer", no_work)
    rgb, depth = frame_files
    for extra, pattern in ((["--out", tmp_path / "nowhere" / "o.png"], "does not exist"),
                           (["--out", tmp_path / "o.npy"], "is written as .png"),
                           (["--out", tmp_path / "o.png", "--save-confidence", tmp_path / "e.jpg"], "confidence"),
                           (["--out", tmp_path / "o.png", "--save-mask", tmp_path / "no" / "m.png"], "does not exist")):
        rc, _, err = cli("repair", "--rgb", rgb, "--depth", depth, *extra)
        assert_one_line_error(rc, err, pattern)


def test_fuse_to_an_unwritable_place_says_so_first_and_open3d_stays_quiet(tmp_path, frames):
    """In a subprocess: what Open3D's C++ side writes reaches the terminal past Python's streams."""
    pytest.importorskip("open3d", reason="the 'mesh' extra (Open3D) is not installed")
    root = _tum_folder(tmp_path / "tum", frames)
    rc, _, err = run("fuse", "--input", root, "--out", tmp_path / "missing" / "m.ply", "--no-repair", "--quiet")
    assert_one_line_error(rc, err, "does not exist")
    rc, out, err = run_subprocess("fuse", "--input", root, "--out", tmp_path / "m.ply", "--no-repair", "--quiet")
    assert rc == 0, err
    assert "[Open3D" not in out + err and "RPly" not in err, err


def test_a_sequence_shows_a_bar_with_its_total(tmp_path, frames, weights, cli):
    root = _tum_folder(tmp_path / "tum", frames)
    rc, _, err = cli("repair", "--input", root, "--out", f"{tmp_path / 'o'}/", "--weights", weights)
    assert rc == 0 and f"{N}/{N}" in err, err
    pytest.importorskip("open3d", reason="the 'mesh' extra (Open3D) is not installed")
    rc, _, err = cli("fuse", "--input", root, "--out", tmp_path / "m.ply", "--weights", weights)
    assert rc == 0 and f"{N}/{N}" in err, err


def test_a_wrong_bit_depth_names_the_option_that_fixes_it(tmp_path, cli, frame_files):
    import cv2

    rgb, _ = frame_files
    d8 = tmp_path / "d8.png"
    cv2.imwrite(str(d8), np.full((72, 96), 100, np.uint8))
    rc, _, err = cli("repair", "--rgb", rgb, "--depth", d8, "--out", tmp_path / "o.png")
    assert_one_line_error(rc, err, "--depth-format uint8_nyu_10m")
    d16 = tmp_path / "d16.png"
    write_depth(d16, np.full((72, 96), 1.0, np.float32), "uint16_mm")
    rc, _, err = cli("repair", "--rgb", rgb, "--depth", d16, "--depth-format", "uint8_nyu_10m", "--out", tmp_path / "o.png")
    assert_one_line_error(rc, err, "--depth-format uint16_mm")
