"""The confidence map (--save-confidence): written for every fill, never refused for its values."""

import cv2
import numpy as np
import pytest

from rgbd_repair.core.errors import RgbdError
from rgbd_repair.io.confidence import error_to_mm, write_error
from rgbd_repair.io.depth import read_depth
from rgbd_repair.io.images import write_rgb
from tests.support import N, write_ros_bag


def test_tiny_and_huge_errors_are_written_not_refused(tmp_path):
    err = np.zeros((4, 5), np.float32)
    err[0, 0], err[0, 1], err[0, 2], err[0, 3] = 0.0003897, 0.0004613, 0.0123, 99.0  # under 0.5 mm, mm, > 65.5 m
    filled = err > 0
    filled[1, 1] = True  # a fill whose expected error is exactly 0
    write_error(tmp_path / "e.png", err, filled)
    mm = cv2.imread(str(tmp_path / "e.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16
    assert mm[0, 0] == 1 and mm[0, 1] == 1 and mm[0, 2] == 12 and mm[0, 3] == 65535 and mm[1, 1] == 1
    assert (mm[~filled] == 0).all()  # measured pixels: 0
    np.testing.assert_array_equal(error_to_mm(err, filled), mm)
    write_error(tmp_path / "e.npy", err, filled)
    np.testing.assert_array_equal(np.load(tmp_path / "e.npy"), err)  # float metres, as computed
    with pytest.raises(RgbdError, match=r"\.png \(16-bit mm\), \.npy or \.pfm"):
        write_error(tmp_path / "e.jpg", err, filled)


@pytest.fixture()
def small_pair(tmp_path, small_frame):
    from rgbd_repair.io.depth import write_depth

    rgb, depth = tmp_path / "rgb" / "f.png", tmp_path / "depth" / "f.png"
    rgb.parent.mkdir()
    depth.parent.mkdir()
    write_rgb(rgb, small_frame.rgb)
    write_depth(depth, small_frame.depth_raw, "uint16_mm")
    return rgb, depth


def test_every_mode_writes_the_map_with_the_shipped_error_head(tmp_path, small_pair, small_frame, cli, frames):
    rgb, depth = small_pair
    rc, _, err = cli("repair", "--rgb", rgb, "--depth", depth, "--out", tmp_path / "o.png", "--save-confidence",
                     tmp_path / "e.png", "--quiet")
    assert rc == 0, err
    mm = cv2.imread(str(tmp_path / "e.png"), cv2.IMREAD_UNCHANGED)
    holes = small_frame.depth_raw == 0
    assert mm.dtype == np.uint16 and (mm[~holes] == 0).all() and (mm[holes] >= 1).all()
    # folder mode with a float output format: the map follows it (float metres)
    rc, _, err = cli("repair", "--rgb-dir", rgb.parent, "--depth-dir", depth.parent, "--out-dir", tmp_path / "dir",
                     "--save-confidence", "1", "--out-format", "float_m", "--quiet")
    assert rc == 0, err
    e = np.load(tmp_path / "dir" / "f_error.npy")
    assert e.dtype == np.float32 and (e[~holes] == 0).all() and (e[holes] > 0).all()
    # a recording: every frame's depth, colour and map, or none of them
    bag = write_ros_bag(tmp_path / "bag", frames, "sqlite3")
    rc, out, err = cli("repair", "--input", bag, "--out", f"{tmp_path / 'seq'}/", "--save-confidence", "1", "--quiet")
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "seq" / "depth").iterdir())
    assert len(names) == N and names == sorted(p.name for p in (tmp_path / "seq" / "error").iterdir())
    assert read_depth(tmp_path / "seq" / "error" / names[0], "uint16_mm").max() > 0
