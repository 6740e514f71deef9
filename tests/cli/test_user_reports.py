"""What a new user hit on real frames from other cameras (issue 14), each as a test."""

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from rgbd_repair import io as rio
from rgbd_repair.core.errors import RgbdError
from tests.support import ROOT, assert_one_line_error, run

WRITABLE = ["uint16_mm", "uint16_tum_5000", "uint16_scale10000_m65535", "uint16_scale4000", "uint8_nyu_10m",
            "middlebury_disp8_dmin200", "sunrgbd_png"]


# ----------------------------------------------------------------------------- data and correctness


def test_sunrgbd_keeps_depth_beyond_8m(tmp_path):
    d = np.array([[0.5, 8.191, 9.5, 12.345]], np.float32)
    rio.write_depth(tmp_path / "s.png", d, "sunrgbd_png")
    back = rio.read_depth(tmp_path / "s.png", "sunrgbd_png", validate=False)
    np.testing.assert_array_equal(back, d)


@pytest.mark.parametrize("fmt", WRITABLE)
def test_every_writable_format_refuses_what_it_cannot_hold(tmp_path, fmt):
    f = rio.get_format(fmt)
    lo, hi = f.range_m
    inside = np.array([[max(lo * 1.01, 0.3), min(hi * 0.99, 5.0)]], np.float32)
    rio.write_depth(tmp_path / "ok.png", inside, fmt)
    back = rio.read_depth(tmp_path / "ok.png", fmt, validate=False)
    assert (back > 0).all()  # nothing became "missing"
    ok = min(max(1.0, lo * 1.5), hi * 0.5)
    far = np.array([[ok, hi * 1.05 if np.isfinite(hi) else ok]], np.float32)
    near = np.array([[ok, lo * 0.4]], np.float32)
    for bad in (far, near):
        if bad[0, 1] == ok or bad[0, 1] <= 0:
            continue
        with pytest.raises(RgbdError, match="do not fit format"):
            rio.write_depth(tmp_path / "bad.png", bad, fmt)
        assert not (tmp_path / "bad.png").exists()
    # a value the tool estimated (not measured) is clipped into the range instead
    est = np.array([[False, True]])
    rio.write_depth(tmp_path / "est.png", far, fmt, estimated=est)
    back = rio.read_depth(tmp_path / "est.png", fmt, validate=False)
    assert back[0, 1] > 0 and back[0, 1] <= hi


def test_kinect_v2_reads_65535_as_missing(tmp_path):
    raw = np.full((4, 5), 20000, np.uint16)
    raw[1, 2] = 65535
    cv2.imwrite(str(tmp_path / "k2.png"), raw)
    d = rio.read_depth(tmp_path / "k2.png", "kinect_v2")
    assert d[1, 2] == 0 and np.allclose(d[0, 0], 2.0)
    rio.write_depth(tmp_path / "o.png", d, "kinect_v2")
    assert not (rio.read_depth_raw(tmp_path / "o.png") == 65535).any()


def test_spurious_near_readings_do_not_pull_the_fill_towards_zero(random_weights, small_frame):
    from rgbd_repair import Repairer

    depth = small_frame.depth_raw.copy()
    depth[0, :6] = 0.05  # sensor artefacts at the frame edge
    rep = Repairer.from_pretrained(random_weights)
    out = rep.complete(small_frame.rgb, depth)
    filled = out.filled
    assert filled.any() and out.depth[filled].min() >= 0.9 * np.percentile(depth[depth > 0], 1) - 1e-6
    assert out.depth[filled].min() > 0.4
    assert np.array_equal(out.depth[depth > 0], depth[depth > 0])  # kept by default


def test_drop_outliers_removes_isolated_specks_only(random_weights, small_frame):
    from rgbd_repair import Repairer
    from rgbd_repair.pipeline.repairer import drop_outliers

    depth = small_frame.depth_true.copy()
    depth[30:32, 40:42] = 0.1  # a 2x2 speck 20x nearer than its surroundings
    found = drop_outliers(depth)
    assert found[30:32, 40:42].all() and found.sum() == 4
    rep = Repairer.from_pretrained(random_weights, outliers="drop")
    out = rep.complete(small_frame.rgb, depth)
    assert out.filled[30:32, 40:42].all() and (out.depth[30:32, 40:42] > 1.0).all()
    keep = ~found
    assert np.array_equal(out.depth[keep], depth[keep])


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_respect_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        rio.write_depth(tmp_path / "d.png", np.full((3, 4), 1.5, np.float32), "uint16_mm")
    finally:
        os.umask(old)
    assert (tmp_path / "d.png").stat().st_mode & 0o777 == mode


def test_16bit_depth_given_as_colour_is_refused(frame_files, tmp_path, random_weights):
    rgb, depth = frame_files
    with pytest.raises(RgbdError, match="16-bit single-channel"):
        rio.read_rgb(depth)
    rc, _, err = run("complete", "--rgb", depth, "--depth", depth, "--out", tmp_path / "o.png", "--weights",
                     random_weights)
    assert_one_line_error(rc, err, "16-bit single-channel image, which is depth")
    assert not (tmp_path / "o.png").exists()


# ----------------------------------------------------------------------------- command line and docs


def test_truncated_png_is_one_line_of_ours(frame_files, tmp_path, random_weights):
    rgb, depth = frame_files
    data = depth.read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    rc, _, err = run("complete", "--rgb", rgb, "--depth", tmp_path / "cut.png", "--out", tmp_path / "o.png",
                     "--weights", random_weights)
    assert "libpng" not in err
    assert_one_line_error(rc, err, "cut.png: not a readable image")


def test_weights_is_one_name_everywhere(frame_files, tmp_path, random_weights):
    rgb, depth = frame_files
    rc, _, err = run("refine", "--rgb", rgb, "--depth", depth, "--out", tmp_path / "r.png", "--weights", "realtime")
    assert rc == 0, err
    rc, _, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--camera", "kinect_v1", "--out", tmp_path / "c.ply",
                     "--weights", "default")
    assert_one_line_error(rc, err, "pointcloud runs no network, so --weights does not apply")
    rc, out, err = run("bench", "--help")
    assert rc == 0 and "--weights" in out


def test_camera_sets_format_and_intrinsics(frame_files, tmp_path):
    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb

    rgb, depth = tmp_path / "vga_rgb.png", tmp_path / "vga_depth.png"  # the presets are for 640x480
    write_rgb(rgb, np.full((480, 640, 3), 120, np.uint8))
    d = np.full((480, 640), 2.0, np.float32)
    d[::7, ::5] = 0
    write_depth(depth, d, "uint16_mm")
    rc, out, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--camera", "kinect_v1", "--out", tmp_path / "c.ply")
    assert rc == 0, err
    assert "fx=525" in out
    rc, out, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--preset", "realsense_d400", "--out", tmp_path / "d.ply")
    assert rc == 0 and "fx=615" in out, err
    rc, _, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--camera", "kinect_v2", "--out", tmp_path / "e.ply")
    assert_one_line_error(rc, err, "camera kinect_v2 has no nominal intrinsics")
    rc, out, _ = run("formats")
    assert rc == 0
    for name in ("kinect_v1", "kinect_v2", "sunrgbd", "realsense_d400", "azure_kinect", "realsense_l515", "tum_fr1"):
        assert name in out
    # --camera on a frame command picks the depth format: TUM's value / 5000
    from rgbd_repair.io.depth import write_depth

    d = rio.read_depth(depth, "uint16_mm")
    write_depth(tmp_path / "tum.png", d, "uint16_tum_5000")
    rc, _, err = run("refine", "--rgb", rgb, "--depth", tmp_path / "tum.png", "--camera", "tum", "--out", tmp_path / "t.png")
    assert rc == 0, err
    rc, _, err = run("refine", "--rgb", rgb, "--depth", tmp_path / "tum.png", "--camera", "nosuch", "--out", tmp_path / "t2.png")
    assert_one_line_error(rc, err, "unknown camera 'nosuch'")


def test_preview_tints_filled_pixels_instead_of_outlining_them():
    from rgbd_repair.viz.preview import colorize, depth_panel, tint

    depth = np.full((40, 60), 2.0, np.float32)
    depth[:, 30:] = 3.0
    grid = np.zeros(depth.shape, bool)
    grid[::3, ::3] = True  # a RealSense-like grid of one-pixel holes
    base = colorize(depth, 1.9, 3.1)
    t = tint(base, grid)
    assert np.array_equal(t[~grid], base[~grid])
    assert (t[grid].astype(int) >= base[grid]).all() and (t[grid] != 255).any()
    panel = depth_panel(None, np.where(grid, 0, depth), depth, grid)
    assert panel.shape[0] == 40 + 22


def test_evaluate_help_lists_methods_and_sources_and_defaults_to_every_source(tiny_dataset, capsys):
    from rgbd_repair.cli.main import main
    from rgbd_repair.evaluation.protocols import task_sources

    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    out = capsys.readouterr().out
    for word in ("examples:", "ours_complete", "ours_complete_refine", "colorization", "joint_bilateral", "sources:"):
        assert word in out
    assert task_sources(tiny_dataset, "train", "completion") == ("nyuv2", "7scenes_redkitchen")
    assert task_sources(tiny_dataset, "train", "sr") == ("nyuv2",)
    rc, _, err = run("evaluate", "--task", "completion", "--data", tiny_dataset, "--source", "nosuch", "--out", "x")
    assert_one_line_error(rc, err, "unknown source 'nosuch'")


def test_folder_mode_reports_files_without_a_partner(tmp_path, small_frame):
    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb

    for d in ("rgb", "depth"):
        (tmp_path / d).mkdir()
    write_rgb(tmp_path / "rgb" / "a.png", small_frame.rgb)
    write_rgb(tmp_path / "rgb" / "lonely.png", small_frame.rgb)
    write_depth(tmp_path / "depth" / "a.png", small_frame.depth_raw, "uint16_mm")
    rc, out, err = run("refine", "--rgb-dir", tmp_path / "rgb", "--depth-dir", tmp_path / "depth",
                       "--out-dir", tmp_path / "o", "--quiet")
    assert rc == 0, err
    assert "1 file without a partner was not processed" in err and "lonely.png (no depth file lonely.*)" in err


def test_pointcloud_help_describes_every_option(capsys):
    from rgbd_repair.cli.main import main

    with pytest.raises(SystemExit):
        main(["pointcloud", "--help"])
    out = capsys.readouterr().out
    assert "colour image registered to the depth" in out and "depth image (e.g. the output of repair)" in out


def test_readme_snippet_runs_as_written(tmp_path, small_frame):
    """The README's Python snippet, with the intrinsics made as it shows."""
    import re

    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb

    readme = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(import rgbd_repair.*?)```", readme, re.S).group(1)
    write_rgb(tmp_path / "color.png", small_frame.rgb)
    write_depth(tmp_path / "depth.png", small_frame.depth_raw, "uint16_mm")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        ns: dict = {}
        exec(compile(code, "README.md", "exec"), ns)
    finally:
        os.chdir(cwd)
    assert len(ns["points"]) == int((ns["out"].depth > 0).sum())
    out = ns["out"]  # the expected error the README's text names, at every fill
    assert out.error is not None and (out.error[out.filled] > 0).all() and (out.error[~out.filled] == 0).all()


def test_no_setuptools_licence_warning():
    text = open(ROOT / "pyproject.toml").read()
    assert 'license = "MIT"' in text and "license = {" not in text


def test_cli_starts_without_torch():
    code = ("import sys; from rgbd_repair.cli import main; main(['formats']); "
            "assert 'torch' not in sys.modules and 'cv2' not in sys.modules, sorted(sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    p = subprocess.run([sys.executable, "-c", "import sys; import rgbd_repair.cli; assert 'torch' not in sys.modules; "
                        "import rgbd_repair; rgbd_repair.__version__"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
