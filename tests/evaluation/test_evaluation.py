"""The evaluation harness end to end on the generated stand-in dataset, and the metrics."""

import json

import numpy as np
import pytest

from rgbd_repair.evaluation.metrics import (
    depth_errors,
    middlebury_disparity_rmse,
    normalised_mae,
    psnr,
    rmse_cm_cropped,
)
from rgbd_repair.evaluation.protocols import evaluate_completion, evaluate_sr


def test_metrics_against_hand_values():
    gt = np.array([[1.0, 2.0], [4.0, 0.0]], np.float32)
    pred = np.array([[1.1, 2.0], [2.0, 5.0]], np.float32)
    e = depth_errors(pred, gt)
    assert e["count"] == 3
    assert e["rmse"] == pytest.approx(np.sqrt((0.01 + 0 + 4) / 3), rel=1e-5)
    assert e["mae"] == pytest.approx(2.1 / 3, rel=1e-5)
    assert e["delta1"] == pytest.approx(2 / 3)
    assert normalised_mae(pred, gt) == pytest.approx((0.1 + 0 + 2) / 3 / 3, rel=1e-5)
    assert psnr(gt, gt) == float("inf")
    big = np.full((20, 20), 2.0, np.float32)
    assert rmse_cm_cropped(big + 0.01, big) == pytest.approx(1.0, rel=1e-4)
    d = np.full((20, 20), 3740 * 160 / 300 / 1000, np.float32)  # disparity 100 at dmin 200
    assert middlebury_disparity_rmse(d, d, 200) == pytest.approx(0.0, abs=1e-6)


def test_evaluate_writes_every_output(tiny_dataset, tmp_path, random_weights):
    out = tmp_path / "c"
    table = evaluate_completion(tiny_dataset, "test", ("tum_fr1_xyz",), 2, out, str(random_weights),
                                methods=["ours_complete", "ours_complete_refine", "nearest", "opencv_telea",
                                         "realsense_left"], progress=False)
    res = json.loads((out / "results.json").read_text())["results"]
    assert set(res["tum_fr1_xyz"]) == {"ours_complete", "ours_complete_refine", "nearest", "opencv_telea", "realsense_left"}
    row = table["all sources"]["nearest"]
    for k in ("rmse_hidden", "mae_hidden", "rel_hidden", "delta1_hidden", "delta3_hidden", "norm_mae_hidden",
              "rmse_observed", "rmse_all", "ms_per_frame"):
        assert k in row
    assert row["rmse_observed"] == 0.0  # measured pixels are kept by every method
    for f in ("results.md", "per_frame.csv", "error_histogram.png"):
        assert (out / f).stat().st_size > 0
    out = tmp_path / "s"
    evaluate_sr(tiny_dataset, "test", ("tum_fr1_xyz",), 4, "bicubic", 2, out, str(random_weights), progress=False)
    res = json.loads((out / "results.json").read_text())["results"]["tum_fr1_xyz"]
    assert {"ours", "bilinear", "bicubic", "joint_bilateral", "guided_filter", "nearest"} <= set(res)
    assert "rmse_cm" in res["bicubic"]
