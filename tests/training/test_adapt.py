"""`rgbd-repair adapt`: a completion network fine-tuned on a camera's own frames, no ground truth
(training.adapt, docs/METHOD.md departure 30)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rgbd_repair import Repairer
from rgbd_repair.core.errors import RgbdError
from rgbd_repair.data.synthetic import demo_frame
from rgbd_repair.io.depth import read_depth, write_depth
from rgbd_repair.io.images import write_rgb
from rgbd_repair.io.index import Frame
from tests.support import assert_one_line_error, run

SMALL = {"widths": [8, 8, 8, 8, 8], "mid_blocks": 1, "step": 1}


@pytest.fixture(scope="module")
def camera_frames(tmp_path_factory):
    """Ten rendered 128x96 frames with sensor-like holes, written as a camera's folder would hold them."""
    root = tmp_path_factory.mktemp("camera")
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    for i in range(10):
        f = demo_frame(128, 96, seed=i)
        write_rgb(root / "rgb" / f"{i:03d}.png", np.roll(f.rgb, 4 * i, axis=1))
        write_depth(root / "depth" / f"{i:03d}.png", np.roll(f.depth_raw, 4 * i, axis=1), "uint16_mm")
    return root


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    """A small GuidedCompletion file with a training recipe, and an x4 GuidedSR beside it, as a weight folder."""
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    d = tmp_path_factory.mktemp("set")
    torch.manual_seed(0)
    net = build_model("completion_guided", **SMALL)
    save_weights(net, d / "completion.safetensors",
                 TrainConfig(task="completion", arch="completion_guided", model=SMALL, crop=256, batch=2,
                             border=0.5, augment=True, loss_norm="rmse", grids={"1": 1.0}), 0, {})
    sr = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1)
    save_weights(sr, d / "sr_guided.safetensors",
                 TrainConfig(task="sr", arch="sr_guided", model={"widths": [8, 8, 8], "mid_blocks": 1}), 0, {})
    (d / "settings.json").write_text(json.dumps({"refiner": {"window": 7}}))
    return d


def _frames(root, n=10):
    nan = float("nan")
    return [Frame("adapt", "train", f"{i:03d}", root / "rgb" / f"{i:03d}.png", root / "depth" / f"{i:03d}.png",
                  "uint16_mm", nan, nan, nan, nan, True, True) for i in range(n)]


def test_adapt_writes_a_weight_folder_that_repairs(tmp_path, camera_frames, small_set):
    from rgbd_repair.training.adapt import adapt

    out = tmp_path / "mine"
    summary = adapt(str(small_set), _frames(camera_frames), out, steps=4, threads=1, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["adapted.json", "completion.safetensors", "settings.json",
                                                     "sr_guided.safetensors"]
    assert not (tmp_path / "mine.partial").exists()
    # every 8th frame held out to choose the step, the rest trained on; the crop fits the frames
    assert summary["held_out"] == 2 and summary["frames"] == 8 and summary["crop"] == 96
    assert set(summary["frames_held_out"]).isdisjoint(summary["frames_used"])
    assert summary["best_step"] in (0, 1, 2, 3, 4)
    assert json.loads((out / "adapted.json").read_text())["steps"] == 4
    before = load_file(str(small_set / "completion.safetensors"))
    after = load_file(str(out / "completion.safetensors"))
    if summary["best_step"] > 0:
        assert any(not torch.equal(before[k], after[k]) for k in before)
    rep = Repairer.from_pretrained(out)
    assert rep.modules["refiner"].config["window"] == 7 and rep.scales == [2, 4, 8]
    f = demo_frame(128, 96, seed=42)
    res = rep.complete(f.rgb, f.depth_raw)
    measured = f.depth_raw > 0
    assert np.array_equal(res.depth[measured], f.depth_raw[measured])
    assert (res.depth > 0).all()


@pytest.mark.parametrize("min_frames", [2, None])
def test_adapt_keeps_the_error_head_with_a_bound_calibrated_on_the_held_out_frames(tmp_path, camera_frames, small_set, monkeypatch,
                                                                                      min_frames):
    """A set with an error head: the folder keeps the head, and its bound is calibrated ('*') on
    the held-out frames' hidden pixels against the adapted network's fills, so max_error works;
    with too few held-out frames (the default minimum is 8; these are 2) or an unchanged network
    the set's own calibration stays, and the summary says why."""
    import shutil

    import rgbd_repair.training.adapt as adapt_module

    if min_frames is not None:
        monkeypatch.setattr(adapt_module, "CALIBRATION_MIN_FRAMES", min_frames)

    from rgbd_repair.nn.error_head import ErrorHead
    from rgbd_repair.pipeline.calibration import apply_bound_calibration
    from rgbd_repair.training.adapt import adapt
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    with_head = tmp_path / "with_head"
    shutil.copytree(small_set, with_head)
    torch.manual_seed(1)
    head = ErrorHead(widths=(8, 8, 8))
    save_weights(head, with_head / "error_head.safetensors",
                 TrainConfig(task="error", arch="error_head", completion="x", model=head.config), 0, {})
    (with_head / "settings.json").write_text(json.dumps({"refiner": {"window": 7}, "confidence": False,
                                                         "bound_calibration": {"tof": [[0.0, 1.0], [0.0, 2.0]]}}))
    out = tmp_path / "mine"
    summary = adapt(str(with_head), _frames(camera_frames), out, steps=2, threads=1, progress=False)
    assert (out / "error_head.safetensors").read_bytes() == (with_head / "error_head.safetensors").read_bytes()
    cal = summary["error_head"]
    assert cal["pixels"] > 0 and {"pixels", "knots", "5cm_before", "5cm_after"} <= set(cal)
    settings = json.loads((out / "settings.json").read_text())
    fresh = not cal.get("kept_starting")
    if min_frames is None:  # 2 held-out frames: too few
        assert not fresh and "too few" in cal["kept_starting"] or "started from" in cal["kept_starting"]
    if fresh:
        assert set(cal) == {"pixels", "knots", "5cm_before", "5cm_after"} and len(cal["knots"][0]) > 1
        assert settings["bound_calibration"] == {"*": cal["knots"]}  # the set's calibration was for its own fills
    else:  # the starting set's calibration, per camera kind, stays
        assert settings["bound_calibration"] == {"tof": [[0.0, 1.0], [0.0, 2.0]]}
    f = demo_frame(128, 96, seed=42)
    plain = Repairer.from_pretrained(out)
    assert not plain.confidence  # the set's own setting: the head runs when asked
    res = Repairer.from_pretrained(out, confidence=True, camera_kind="tof").complete(f.rgb, f.depth_raw)
    raw = Repairer.from_pretrained(out, confidence=True, bound_calibration={}).complete(f.rgb, f.depth_raw)
    knots = cal["knots"] if fresh else [[0.0, 1.0], [0.0, 2.0]]
    np.testing.assert_allclose(res.error_bound, apply_bound_calibration(raw.error_bound, knots), rtol=1e-5)
    bound = float(np.median(res.error_bound[f.depth_raw == 0]))
    cut = Repairer.from_pretrained(out, max_error=bound, camera_kind="tof").complete(f.rgb, f.depth_raw)
    assert not cut.filled[(f.depth_raw == 0) & (res.error_bound > bound)].any()


def test_adapt_refuses_what_it_cannot_learn_from(tmp_path, camera_frames, small_set):
    from rgbd_repair.training.adapt import adapt

    with pytest.raises(RgbdError, match="at least 8 frames"):
        adapt(str(small_set), _frames(camera_frames, 5), tmp_path / "a", steps=1, progress=False)
    dense = tmp_path / "dense"
    (dense / "rgb").mkdir(parents=True)
    (dense / "depth").mkdir()
    for i in range(8):
        f = demo_frame(128, 96, seed=i)
        write_rgb(dense / "rgb" / f"{i:03d}.png", f.rgb)
        write_depth(dense / "depth" / f"{i:03d}.png", f.depth_true, "uint16_mm")
    with pytest.raises(RgbdError, match="own holes"):
        adapt(str(small_set), _frames(dense, 8), tmp_path / "b", steps=1, progress=False)
    (tmp_path / "c").mkdir()
    with pytest.raises(RgbdError, match="already exists"):
        adapt(str(small_set), _frames(camera_frames), tmp_path / "c", steps=1, progress=False)
    sr_only = tmp_path / "sr_only"
    sr_only.mkdir()
    (sr_only / "sr_guided.safetensors").write_bytes((small_set / "sr_guided.safetensors").read_bytes())
    with pytest.raises(RgbdError, match="no GuidedCompletion"):
        adapt(str(sr_only), _frames(camera_frames), tmp_path / "d", steps=1, progress=False)


def test_adapt_cli_end_to_end(tmp_path, camera_frames, small_set):
    out = tmp_path / "mine"
    rc, stdout, err = run("adapt", "--rgb-dir", camera_frames / "rgb", "--depth-dir", camera_frames / "depth",
                          "--weights", small_set / "completion.safetensors", "--out", out, "--steps", 2,
                          "--threads", 1, "--quiet")
    assert rc == 0, err
    assert "on 8 frames (2 steps)" in stdout and f"--weights {out}" in stdout
    assert (out / "completion.safetensors").is_file() and not (out / "sr_guided.safetensors").exists()
    rc, _, err = run("complete", "--rgb", camera_frames / "rgb" / "003.png", "--depth", camera_frames / "depth" / "003.png",
                     "--out", tmp_path / "filled.png", "--weights", out)
    assert rc == 0, err
    raw = read_depth(camera_frames / "depth" / "003.png", "uint16_mm")
    filled = read_depth(tmp_path / "filled.png", "uint16_mm")
    assert (filled > 0).all() and np.array_equal(filled[raw > 0], raw[raw > 0])
    rc, _, err = run("adapt", "--rgb-dir", camera_frames / "rgb", "--depth-dir", camera_frames / "depth", "--out", out)
    assert_one_line_error(rc, err, "already exists")
    rc, _, err = run("adapt", "--out", tmp_path / "x")
    assert_one_line_error(rc, err, "--rgb-dir")


def test_adapt_reads_a_recording(tmp_path, small_set):
    """--input: a TUM folder read through rgbd_repair.recordings, every --every-th frame up to --limit."""
    from tests.support import _tum_folder

    frames = []
    for i in range(12):
        f = demo_frame(128, 96, seed=i)
        frames.append((np.roll(f.rgb, 4 * i, axis=1), np.roll(f.depth_raw, 4 * i, axis=1), None))
    tum = _tum_folder(tmp_path / "tum", frames)
    out = tmp_path / "mine"
    rc, stdout, err = run("adapt", "--input", tum, "--every", 1, "--limit", 10, "--steps", 1, "--threads", 1,
                          "--weights", small_set, "--out", out, "--quiet")
    assert rc == 0, err
    assert "on 8 frames (1 step)" in stdout
    summary = json.loads((out / "adapted.json").read_text())
    assert summary["held_out"] == 2 and len(summary["frames_used"]) == 8
    rc, stdout, err = run("adapt", "--input", tum, "--every", 2, "--steps", 1, "--threads", 1,
                          "--weights", small_set, "--out", tmp_path / "few", "--quiet")
    assert_one_line_error(rc, err, "at least 8 frames")  # 6 of the 12 frames


def test_adapt_fine_tunes_the_mixer_on_the_adapted_fills(tmp_path, camera_frames, small_set):
    """A set with a fill mixer: the folder holds a mixer fine-tuned on the adapted network's fills
    of the same frames (chosen on the held-out ones), no error head, and the mix's bound calibrated."""
    import shutil

    from rgbd_repair.nn.mixer import FillMixer
    from rgbd_repair.training.adapt import adapt
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    with_mixer = tmp_path / "with_mixer"
    shutil.copytree(small_set, with_mixer)
    torch.manual_seed(1)
    mixer = FillMixer(widths=(8, 8, 8), mid_blocks=1)
    save_weights(mixer, with_mixer / "mixer.safetensors",
                 TrainConfig(task="mix", arch="mixer", networks=[{"weights": "x"}], model=mixer.config, batch=2,
                             border=0.5, augment=True), 0, {})
    out = tmp_path / "mine"
    summary = adapt(str(with_mixer), _frames(camera_frames), out, steps=4, threads=1, progress=False)
    assert (out / "mixer.safetensors").is_file() and not (out / "error_head.safetensors").exists()
    mixed = summary["mixer"]
    assert mixed["steps"] == 2 and mixed["best_step"] in (0, 1, 2)
    assert {"before", "after", "network"} <= set(mixed["held_out_ratio_to_telea"])
    assert mixed["held_out_ratio_to_telea"]["after"] <= mixed["held_out_ratio_to_telea"]["before"]
    assert summary["error_head"]["pixels"] > 0  # the mix's bound, calibrated on the held-out frames
    rep = Repairer.from_pretrained(out)
    assert rep.mix and "mixer" in rep.modules
    f = demo_frame(128, 96, seed=42)
    res = rep.repair(f.rgb, f.depth_raw)
    assert np.array_equal(res.depth[f.depth_raw > 0], f.depth_raw[f.depth_raw > 0])
