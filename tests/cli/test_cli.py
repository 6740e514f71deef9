"""The command line, driven as a user would: a subprocess on small generated frames."""

import json

import cv2
import numpy as np
import pytest

from rgbd_repair.io.depth import read_depth, read_depth_raw, write_depth
from rgbd_repair.io.images import write_rgb
from tests.support import assert_one_line_error, run, run_subprocess  # noqa: F401


def test_version_and_help(capsys):
    from rgbd_repair.cli.main import main

    rc, out, _ = run_subprocess("--version")  # a real process: the entry point, and no PyTorch for it
    assert rc == 0 and out.startswith("rgbd-repair ")
    for cmd in ("repair", "complete", "refine", "upsample", "pointcloud", "demo", "export", "train", "evaluate", "bench"):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        out = capsys.readouterr().out
        assert e.value.code == 0 and "usage:" in out, cmd
        if cmd not in ("evaluate", "bench"):
            assert "examples:" in out, cmd


def test_complete_keeps_measured_pixels_and_writes_16bit(frame_files, random_weights, tmp_path):
    rgb, depth = frame_files
    out, mask, prev = tmp_path / "filled.png", tmp_path / "mask.png", tmp_path / "preview.png"
    rc, stdout, err = run("complete", "--rgb", rgb, "--depth", depth, "--out", out, "--weights", random_weights,
                          "--save-mask", mask, "--save-preview", prev)
    assert rc == 0, err
    raw_in, raw_out = read_depth_raw(depth), read_depth_raw(out)
    assert raw_out.dtype == np.uint16 and raw_out.shape == raw_in.shape
    m = raw_in > 0
    assert np.array_equal(raw_out[m], raw_in[m]) and (raw_out > 0).all()
    filled = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED) > 0
    assert np.array_equal(filled, ~m)
    assert cv2.imread(str(prev)).shape[0] > raw_in.shape[0]


@pytest.mark.parametrize("cmd", ["repair", "refine"])
def test_repair_and_refine(frame_files, random_weights, tmp_path, cmd):
    rgb, depth = frame_files
    out = tmp_path / f"{cmd}.png"
    extra = [] if cmd == "refine" else ["--weights", random_weights]
    rc, _, err = run(cmd, "--rgb", rgb, "--depth", depth, "--out", out, *extra)
    assert rc == 0, err
    assert read_depth_raw(out).shape == read_depth_raw(depth).shape


def test_upsample_and_repair_scale(tmp_path, small_frame, random_weights):
    write_rgb(tmp_path / "rgb.png", small_frame.rgb)
    write_depth(tmp_path / "lr.png", small_frame.depth_raw[::4, ::4].copy(), "uint16_tum_5000")
    rc, _, err = run("upsample", "--rgb", tmp_path / "rgb.png", "--depth", tmp_path / "lr.png", "--depth-format", "tum",
                     "--scale", 4, "--out", tmp_path / "hr.png", "--weights", random_weights)
    assert rc == 0, err
    hr = read_depth(tmp_path / "hr.png", "uint16_tum_5000")
    assert hr.shape == small_frame.depth_raw.shape
    rc, _, err = run("upsample", "--rgb", tmp_path / "rgb.png", "--depth", tmp_path / "lr.png", "--depth-format", "tum",
                     "--scale", 4, "--out", tmp_path / "hr.npy", "--out-format", "float_m", "--weights", random_weights)
    assert rc == 0, err
    assert np.load(tmp_path / "hr.npy").dtype == np.float32


@pytest.mark.parametrize("workers", [1, 2])
def test_folder_mode_skips_a_corrupt_frame(tmp_path, small_frame, random_weights, workers):
    rgb_dir, depth_dir, out_dir = tmp_path / "rgb", tmp_path / "depth", tmp_path / "out"
    rgb_dir.mkdir()
    depth_dir.mkdir()
    for i in range(3):
        write_rgb(rgb_dir / f"f{i}.png", small_frame.rgb)
        write_depth(depth_dir / f"f{i}.png", small_frame.depth_raw, "uint16_mm")
    (depth_dir / "f1.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    rc, out, err = run("complete", "--rgb-dir", rgb_dir, "--depth-dir", depth_dir, "--out-dir", out_dir,
                       "--weights", random_weights, "--quiet", "--workers", workers)
    assert rc == 1
    assert sorted(p.name for p in out_dir.iterdir()) == ["f0.png", "f2.png"]
    assert "f1" in err and "1 failed" in err and "Traceback" not in err
    assert "2 of 3 frames" in out


def test_associations_file(tmp_path, small_frame):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    write_rgb(tmp_path / "rgb" / "1.0.png", small_frame.rgb)
    write_depth(tmp_path / "depth" / "1.1.png", small_frame.depth_raw, "uint16_tum_5000")
    (tmp_path / "assoc.txt").write_text("# ts rgb ts depth\n1.0 rgb/1.0.png 1.1 depth/1.1.png\n")
    rc, _, err = run("refine", "--associations", tmp_path / "assoc.txt", "--out-dir", tmp_path / "o",
                     "--depth-format", "tum", "--quiet")
    assert rc == 0, err
    assert (tmp_path / "o" / "1.1.png").exists()


def test_pointcloud_one_point_per_valid_pixel_and_scaled_intrinsics(frame_files, tmp_path, small_frame):
    rgb, depth = frame_files
    cam = tmp_path / "cam.json"
    intr = small_frame.intrinsics
    # Open3D writes intrinsic_matrix column-major
    cam.write_text(json.dumps({"width": 96, "height": 72,
                               "intrinsic_matrix": [intr.fx, 0, 0, 0, intr.fy, 0, intr.cx, intr.cy, 1]}))
    out = tmp_path / "cloud.ply"
    rc, stdout, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--intrinsics", cam, "--out", out)
    assert rc == 0, err
    n_valid = int((read_depth_raw(depth) > 0).sum())
    head = out.read_bytes().split(b"end_header\n")[0].decode()
    assert f"element vertex {n_valid}" in head and "binary_little_endian" in head
    assert out.stat().st_size == len(head) + len("end_header\n") + n_valid * 15
    # the same camera at 4x the resolution: intrinsics scale by 4
    big = tmp_path / "big"
    big.mkdir()
    d4 = cv2.resize(small_frame.depth_true, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
    write_depth(big / "d.png", d4, "uint16_mm")
    write_rgb(big / "c.png", cv2.resize(small_frame.rgb, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST))
    rc, stdout, err = run("pointcloud", "--rgb", big / "c.png", "--depth", big / "d.png", "--intrinsics", cam,
                          "--out", big / "c.ply")
    assert rc == 0, err
    assert f"fx={intr.fx * 4:g}" in stdout


def test_bad_inputs_give_one_line_errors(frame_files, tmp_path, random_weights):
    rgb, depth = frame_files
    rc, _, err = run("complete", "--rgb", rgb, "--depth", tmp_path / "missing.png", "--out", tmp_path / "o.png",
                     "--weights", random_weights)
    assert_one_line_error(rc, err, "missing.png: no such file")
    rc, _, err = run("refine", "--rgb", rgb, "--depth", depth, "--out", depth)
    assert_one_line_error(rc, err, "is an input file")
    rc, _, err = run("refine", "--rgb", rgb, "--depth", depth, "--out", tmp_path / "o.png", "--depth-format", "bogus")
    assert_one_line_error(rc, err, "unknown depth format 'bogus'")
    rc, _, err = run("refine", "--rgb", rgb, "--depth", depth, "--out", tmp_path / "o.png", "--depth-format", "nyu")
    assert_one_line_error(rc, err, "expects 8-bit")
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10, 3), np.uint8))
    rc, _, err = run("refine", "--rgb", tmp_path / "small.png", "--depth", depth, "--out", tmp_path / "o.png")
    assert_one_line_error(rc, err, "register/resize them")
    rc, _, err = run("refine", "--rgb", rgb, "--depth", depth, "--out", tmp_path / "nodir" / "o.png")
    assert_one_line_error(rc, err, "does not exist")
    (tmp_path / "a_file").write_text("x")  # an output folder that cannot be created or written
    rc, _, err = run("refine", "--rgb", rgb, "--depth", depth, "--out", tmp_path / "a_file" / "o.png")
    assert_one_line_error(rc, err, "is a file, not a folder")
    rc, _, err = run("refine", "--rgb-dir", tmp_path, "--depth-dir", tmp_path, "--out-dir", tmp_path / "a_file" / "sub")
    assert_one_line_error(rc, err, "cannot create the output folder")
    assert not (tmp_path / "o.png").exists()


def test_export_runs_at_an_untraced_size(tmp_path, random_weights):
    import onnxruntime as ort

    out = tmp_path / "completion.onnx"
    rc, _, err = run("export", "--model", "completion", "--out", out, "--weights", random_weights)
    assert rc == 0, err
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    d = np.random.default_rng(0).random((1, 1, 45, 71), dtype=np.float32) + 1
    res = sess.run(None, {"depth": d, "mask": np.ones_like(d), "base": d})[0]
    assert res.shape == d.shape


def test_demo_writes_its_outputs(tmp_path):
    rc, out, err = run("demo", "--out", tmp_path / "demo")  # the shipped default weights
    assert rc == 0, err
    for name in ("rgb.png", "depth_raw.png", "depth_repaired.png", "filled_mask.png", "preview.png",
                 "cloud_repaired.ply", "preview_x4.png"):
        assert (tmp_path / "demo" / name).exists(), name
    assert "hidden-pixel RMSE" in out


def test_mesh_without_open3d_says_how_to_install(frame_files, tmp_path):
    try:
        import open3d  # noqa: F401

        pytest.skip("Open3D is installed here")
    except ImportError:
        pass
    rgb, depth = frame_files
    rc, _, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--fx", 79, "--fy", 79, "--cx", 47.5, "--cy", 35.5,
                     "--out", tmp_path / "c.ply", "--mesh", tmp_path / "m.ply")
    assert_one_line_error(rc, err, "pip install 'rgbd-repair[mesh]'")
    assert not (tmp_path / "c.ply").exists()


@pytest.mark.data
def test_complete_a_real_16bit_kinect_frame(tmp_path, random_weights):
    from rgbd_repair.nn.weights import registry
    from tests.support import shared_data_or_skip

    data = shared_data_or_skip()
    from rgbd_repair.io.index import read_index

    f = read_index(data, source="tum_fr1_xyz")[0]
    weights = "default" if "default" in registry() else random_weights
    out = tmp_path / "filled.png"
    rc, _, err = run("complete", "--rgb", f.rgb_path, "--depth", f.depth_path, "--depth-format", f.depth_format,
                     "--out", out, "--weights", weights)
    assert rc == 0, err
    raw_in, raw_out = read_depth_raw(f.depth_path), read_depth_raw(out)
    assert raw_out.dtype == np.uint16 and raw_out.shape == raw_in.shape
    assert np.array_equal(raw_out[raw_in > 0], raw_in[raw_in > 0])
    assert (raw_in == 0).any() and (raw_out > 0).all()


@pytest.mark.parametrize("hw", [(1, 1), (3, 5)])
def test_tiny_frames(tmp_path, random_weights, hw):
    rgb = np.full((*hw, 3), 90, np.uint8)
    depth = np.full(hw, 1.5, np.float32)
    depth.flat[-1] = 0 if depth.size > 1 else 1.5
    write_rgb(tmp_path / "c.png", rgb)
    write_depth(tmp_path / "d.png", depth, "uint16_mm")
    rc, _, err = run("repair", "--rgb", tmp_path / "c.png", "--depth", tmp_path / "d.png", "--out", tmp_path / "o.png",
                     "--weights", random_weights)
    assert rc == 0, err
    out = read_depth_raw(tmp_path / "o.png")
    assert out.shape == hw and (out > 0).all()


def test_huge_frame_is_refused_with_a_message(tmp_path, random_weights):
    write_rgb(tmp_path / "c.png", np.zeros((3000, 4000, 3), np.uint8))
    write_depth(tmp_path / "d.png", np.full((3000, 4000), 2.0, np.float32), "uint16_mm")
    rc, _, err = run("complete", "--rgb", tmp_path / "c.png", "--depth", tmp_path / "d.png", "--out", tmp_path / "o.png",
                     "--weights", random_weights)
    assert_one_line_error(rc, err, "d.png: depth is 4000x3000, over the 8 MP limit")
    assert not (tmp_path / "o.png").exists()


def test_mesh_with_open3d(frame_files, tmp_path):
    pytest.importorskip("open3d", exc_type=ImportError)
    rgb, depth = frame_files
    rc, out, err = run("pointcloud", "--rgb", rgb, "--depth", depth, "--fx", 79, "--fy", 79, "--cx", 47.5, "--cy", 35.5,
                       "--out", tmp_path / "c.ply", "--mesh", tmp_path / "m.ply")
    assert rc == 0, err
    assert (tmp_path / "m.ply").stat().st_size > 0 and "triangles" in out


def test_bench_prints_a_table_and_strict_json(random_weights, cli):
    rc, out, err = cli("bench", "--size", "64x48", "--runs", "1", "--weights", random_weights)
    assert rc == 0, err
    assert "| module | median ms | fps | GFLOP | GFLOP/s | floor ms | x floor | peak MB |" in out and "matmul peak" in out
    rc, out, err = cli("bench", "--size", "64x48", "--runs", "1", "--weights", random_weights, "--json", "--worst-case")
    assert rc == 0, err
    assert "NaN" not in out and "Infinity" not in out  # strict JSON
    res = json.loads(out)
    rows = {r["module"]: r for r in res["rows"]}
    assert set(rows) == {"complete", "refine", "upsample x4", "complete + refine", "repair x4 (64x48 -> 256x192)"}
    worst = {r["module"]: r for r in res["worst_case"]}
    assert set(worst) == {"complete", "refine", "complete + refine", "upsample x4"}
    for r in worst.values():
        assert {"typical", "noise + random colour", "90% holes", "one valid pixel"} <= set(r)
        assert r["worst_over_typical"] >= 1.0
    assert all(r["median_ms"] > 0 for r in rows.values()) and rows["refine"]["gflop"] is None
    assert rows["complete"]["gflop"] > 0 and res["peak_gflop_per_s"] > 0 and res["size"] == "64x48"
    assert all(r["peak_extra_mb"] >= 0 for r in rows.values())


def test_export_sr_takes_the_network_of_the_grid_asked(tmp_path):
    """Weights with a network per pixel grid: `export --model sr --lr-grid corner` writes the
    corner-grid network, the default the center-grid one."""
    import onnxruntime as ort
    import torch

    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.nn.super_resolution import guided_inputs
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    nets = {}
    (tmp_path / "w").mkdir()
    for grid, seed in (("both", 0), ("corner", 1)):
        torch.manual_seed(seed)
        nets[grid] = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1).eval()
        torch.nn.init.normal_(nets[grid].out.weight, std=0.1)
        save_weights(nets[grid], tmp_path / "w" / f"{grid}.safetensors",
                     TrainConfig(task="sr", arch="sr_guided", sr_grid=grid, model=nets[grid].config), 0, {})
    rgb = torch.rand(1, 3, 36, 52) * 255
    x, mu = guided_inputs(rgb, torch.rand(1, 1, 9, 13) + 1, 4, "corner")
    for grid, name in (("corner", "corner"), ("center", "both")):
        out = tmp_path / f"sr_{grid}.onnx"
        rc, _, err = run("export", "--model", "sr", "--lr-grid", grid, "--out", out, "--weights", tmp_path / "w")
        assert rc == 0, err
        sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
        got = sess.run(None, dict(zip([i.name for i in sess.get_inputs()], (x.numpy(), mu.numpy()))))[0]
        with torch.no_grad():
            assert np.allclose(got, nets[name](x, mu).numpy(), atol=1e-4)
