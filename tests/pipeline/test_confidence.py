"""The error head (a confidence for every filled pixel): its inputs, gradients, a small batch
overfitted, training end to end on the generated stand-in dataset, and the calibration table."""

import json

import numpy as np
import pytest
import torch

from rgbd_repair.classical.fills import nearest_fill, nearest_fill_distance
from rgbd_repair.evaluation.metrics import error_calibration
from rgbd_repair.nn.completion import GuidedCompletion
from rgbd_repair.nn.error_head import ErrorHead
from rgbd_repair.training.config import TrainConfig
from rgbd_repair.training.loop import save_weights, train
from rgbd_repair.training.losses import error_head_loss


def test_nearest_fill_distance_matches_the_formula():
    d = np.zeros((25, 37), np.float32)
    d[12, 30] = 2.0
    d[0, 0] = 1.0
    fill, dist = nearest_fill_distance(d)
    ys, xs = np.mgrid[:25, :37]
    a, b = np.hypot(ys - 12, xs - 30), np.hypot(ys, xs)
    ref = np.minimum(a, b)
    assert np.all(np.abs(dist - ref) <= 0.02 * ref + 1e-6) and dist[12, 30] == 0 == dist[0, 0]
    clear = np.abs(a - b) > 0.05 * ref + 1      # pixels whose nearest measured pixel is unambiguous
    assert np.array_equal(fill[clear], np.where(a < b, 2.0, 1.0)[clear])
    rng = np.random.default_rng(0)
    d = rng.uniform(1, 3, (97, 131)).astype(np.float32)
    d[rng.random(d.shape) < 0.9] = 0
    fill, _ = nearest_fill_distance(d)
    assert np.array_equal(fill[d > 0], d[d > 0]) and (fill > 0).all()
    assert (fill == nearest_fill(None, d)).mean() > 0.9   # the exact transform's choice nearly everywhere
    assert not nearest_fill_distance(np.zeros((3, 3), np.float32))[1].any()


def test_error_head_shapes_units_and_gradients():
    torch.manual_seed(0)
    head = ErrorHead()
    for h, w in ((37, 53), (64, 64), (9, 130)):
        rgb = torch.rand(2, 3, h, w) * 255
        mask = (torch.rand(2, 1, h, w) > 0.3).float()
        fill = 1 + torch.rand(2, 1, h, w)
        out = head(rgb, mask, fill, fill, torch.rand(2, 1, h, w) * 30)
        assert out.shape == (2, 4, h, w) and (out > 0).all()
    # an error in the network's relative units: the same frame 3x farther has a 3x larger error
    x = [torch.rand(1, 3, 32, 48) * 255, torch.ones(1, 1, 32, 48), 1 + torch.rand(1, 1, 32, 48)]
    near = x[2].clone()
    a = head(*x, near, torch.zeros(1, 1, 32, 48))
    b = head(x[0], x[1], 3 * x[2], 3 * near, torch.zeros(1, 1, 32, 48))
    assert torch.allclose(3 * a, b, rtol=1e-4)
    a.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in head.parameters())


def test_error_head_overfits_a_small_batch():
    torch.manual_seed(0)
    frozen = GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=0).eval()
    g = torch.Generator().manual_seed(1)
    depth = 1 + torch.rand(4, 1, 48, 48, generator=g)
    mask = (torch.rand(4, 1, 48, 48, generator=g) > 0.4).float()
    b = {"depth": depth * mask, "mask": mask, "rgb": torch.rand(4, 3, 48, 48, generator=g) * 255,
         "target": depth, "scored": 1 - mask}
    from rgbd_repair.training.losses import error_head_inputs

    b["base"] = error_head_inputs(b["depth"])[0]
    head = ErrorHead()
    opt = torch.optim.Adam(head.parameters(), 3e-3)
    first = None
    for _ in range(150):
        loss = error_head_loss(head, frozen, b)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.3 * first


def test_calibration_table():
    pred = np.array([0.005, 0.01, 0.04, 0.2])
    err = np.array([0.002, 0.03, 0.08, 0.5])
    c = error_calibration(pred, err, (0.01, 0.05))
    assert c["kept_1cm"] == 0.5 and c["within_1cm"] == 0.5
    assert c["kept_5cm"] == 0.75 and c["within_5cm"] == pytest.approx(2 / 3)


def test_train_error_head_end_to_end(tiny_dataset, tmp_path):
    torch.manual_seed(0)
    net = GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=0, step=2)
    comp = tmp_path / "completion.safetensors"
    save_weights(net, comp, TrainConfig(task="completion", arch="completion_guided", model=net.config), 0, {})
    cfg = TrainConfig(task="error", arch="error_head", completion=str(comp), data=str(tiny_dataset),
                      out=str(tmp_path / "run"), steps=3, batch=2, crop=32, lr=1e-3, val_every=3, ckpt_every=3,
                      log_every=1, border=0.5, augment=True)
    res = train(cfg, progress=False)
    assert {"error_rel_mae", "fallback_ratio", "kept_5cm", "within_5cm"} <= set(res)
    assert 0 < res["fallback_ratio"] <= 1.5
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "val"] == [0, 3]
    from rgbd_repair.nn.weights import load_module

    assert isinstance(load_module(tmp_path / "run" / "best.safetensors"), ErrorHead)


@pytest.fixture(scope="module")
def head_repairer(tmp_path_factory):
    """A small guided completion network and an error head, randomly initialised, as one Repairer's files."""
    from rgbd_repair.pipeline.repairer import Repairer

    d = tmp_path_factory.mktemp("head")
    torch.manual_seed(0)
    net = GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=0)
    save_weights(net, d / "completion.safetensors", TrainConfig(task="completion", arch="completion_guided",
                                                                model=net.config), 0, {})
    head = ErrorHead()
    save_weights(head, d / "error_head.safetensors", TrainConfig(task="error", arch="error_head", completion="x",
                                                                 model=head.config), 0, {})
    return d, Repairer


def test_repairer_returns_the_error_and_drops_fills_above_the_bound(head_repairer, small_frame):
    d, Repairer = head_repairer
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    plain = Repairer.from_pretrained(d, confidence=False).repair(rgb, depth)
    assert plain.error is None
    res = Repairer.from_pretrained(d).repair(rgb, depth)
    assert res.error.shape == depth.shape and (res.error[depth > 0] == 0).all() and (res.error[depth == 0] > 0).all()
    assert np.array_equal(res.depth, plain.depth)          # the confidence alone changes nothing
    assert res.error_bound.shape == depth.shape and (res.error_bound[depth > 0] == 0).all()
    bound = float(np.median(res.error_bound[depth == 0]))
    cut = Repairer.from_pretrained(d, max_error=bound).repair(rgb, depth)
    dropped = (depth == 0) & (res.error_bound > bound)
    assert dropped.any() and (cut.depth[dropped] == 0).all() and not cut.filled[dropped].any()
    assert np.array_equal(cut.depth[depth > 0], depth[depth > 0])
    full = Repairer.from_pretrained(d).complete(rgb, depth)     # before the refiner: the kept fills unchanged
    part = Repairer.from_pretrained(d, max_error=bound).complete(rgb, depth)
    assert np.array_equal(part.depth[~dropped], full.depth[~dropped]) and (part.depth[dropped] == 0).all()
    # at x2 the error map is at the output resolution and the bound applies there
    up = Repairer.from_pretrained(d, max_error=bound)
    with pytest.raises(Exception):
        up.repair(rgb, depth, scale=2)  # no x2 network in these weights


def test_bound_scale_per_camera_kind(head_repairer, small_frame):
    """The 90 % bound through the camera kind's calibration knots (unchanged for a kind not
    calibrated), proportional past the last knot, and max_error compares the calibrated bound."""
    from rgbd_repair.core.cameras import CAMERAS
    from rgbd_repair.core.errors import RgbdError
    from rgbd_repair.data.sources import SOURCE_KINDS

    kinds = {"structured_light", "stereo", "tof"}
    assert {c.kind for c in CAMERAS.values()} <= kinds | {""} and set(SOURCE_KINDS.values()) <= kinds
    assert CAMERAS["realsense_d435"].kind == "stereo" and CAMERAS["kinect_v1"].kind == "structured_light"
    d, Repairer = head_repairer
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    base = Repairer.from_pretrained(d).complete(rgb, depth)
    hi = float(base.error_bound.max())
    mid = float(np.median(base.error_bound[depth == 0]))
    cal = {"stereo": [[0.0, 2 * hi], [0.0, hi]], "tof": [[0.0, mid], [0.0, 2 * mid]]}  # x0.5; x2 (past the knot too)
    for kind, f in (("stereo", 0.5), ("tof", 2.0), ("structured_light", 1.0), (None, 1.0)):
        res = Repairer.from_pretrained(d, bound_calibration=cal, camera_kind=kind).complete(rgb, depth)
        np.testing.assert_allclose(res.error_bound, f * base.error_bound, rtol=1e-5)
        np.testing.assert_array_equal(res.error, base.error)  # the expected error is not rescaled
    bent = Repairer.from_pretrained(d, bound_calibration={"stereo": [[0.0, mid, 2 * hi], [0.0, mid / 4, 2 * hi]]},
                                    camera_kind="stereo")
    b = base.error_bound[depth == 0]
    np.testing.assert_allclose(bent.calibrated_bound(b), np.interp(b, [0.0, mid, 2 * hi], [0.0, mid / 4, 2 * hi]), rtol=1e-5)
    cut = Repairer.from_pretrained(d, bound_calibration=cal, camera_kind="stereo", max_error=mid).complete(rgb, depth)
    kept = (depth == 0) & (0.5 * base.error_bound <= mid)
    assert cut.filled[kept].all() and not cut.filled[(depth == 0) & ~kept].any()
    with pytest.raises(RgbdError, match="bound_calibration"):
        Repairer.from_pretrained(d, bound_calibration={"tof": [[0.1, 0.0], [0.0, 1.0]]}, camera_kind="tof")
    # "*" (an adapted folder's calibration) serves every kind, a kind of its own first
    star = {"*": [[0.0, 2 * hi], [0.0, hi]], "tof": [[0.0, mid], [0.0, 2 * mid]]}
    for kind, f in (("stereo", 0.5), (None, 0.5), ("tof", 2.0)):
        res = Repairer.from_pretrained(d, bound_calibration=star, camera_kind=kind).complete(rgb, depth)
        np.testing.assert_allclose(res.error_bound, f * base.error_bound, rtol=1e-5)


def test_fit_bound_calibration_keeps_what_its_definition_keeps():
    """Each knot (t, M): at least 92 % of the fills with bound <= t are within M, and the next
    larger bound breaks it; through the knots max_error M keeps exactly the fills with bound <= t."""
    from rgbd_repair.pipeline.calibration import BOUND_TARGET, apply_bound_calibration, fit_bound_calibration

    rng = np.random.default_rng(0)
    bound = rng.uniform(0.0, 0.4, 20000)
    err = bound * rng.uniform(0.0, 1.6, bound.size)  # a bound too bold for some of them
    kb, kg = fit_bound_calibration(err, bound)
    assert kb[0] == 0.0 and kg[0] == 0.0 and len(kb) > 3 and np.all(np.diff(kb) > 0) and np.all(np.diff(kg) > 0)
    order = np.sort(bound)
    for t, m in zip(kb[1:], kg[1:]):
        kept = bound <= t
        assert (err[kept] <= m).mean() >= BOUND_TARGET
        if t < order[-1]:  # the next bound: every fill up to it falls short
            nxt = order[np.searchsorted(order, t, side="right")]
            assert (err[bound <= nxt] <= m).mean() < BOUND_TARGET
    cal = apply_bound_calibration(bound, [kb, kg])
    for t, m in zip(kb[1:], kg[1:]):
        assert np.array_equal(cal <= m + 1e-7, bound <= t)


def test_fallback_takes_the_nearest_fill_where_it_is_expected_better(head_repairer, small_frame):
    d, Repairer = head_repairer
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    from rgbd_repair.classical.fills import nearest_fill_distance

    rep = Repairer.from_pretrained(d, fallback=True)
    res = rep.complete(rgb, depth)
    raw = Repairer.from_pretrained(d).complete(rgb, depth)
    near = nearest_fill_distance(depth)[0]
    took = (depth == 0) & (res.depth != raw.depth)
    assert np.allclose(res.depth[took], near[took])
    assert (res.error <= raw.error + 1e-7).all()


def test_error_head_exports_and_runs_in_onnxruntime(head_repairer, small_frame):
    d, Repairer = head_repairer
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    a = Repairer.from_pretrained(d).complete(rgb, depth)
    b = Repairer.from_pretrained(d, backend="onnxruntime").complete(rgb, depth)
    assert np.abs(a.error - b.error).max() < 1e-4


def test_no_head_no_confidence(small_frame):
    from rgbd_repair.core.errors import RgbdError
    from rgbd_repair.pipeline.repairer import Repairer

    with pytest.raises(RgbdError, match="error head"):
        Repairer(GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=0), max_error=0.05)


def test_cli_writes_the_confidence_and_drops_fills(head_repairer, frame_files, tmp_path):
    from rgbd_repair.cli.main import main
    from rgbd_repair.io.depth import read_depth

    d, _ = head_repairer
    rgb, depth = frame_files
    raw = read_depth(depth, "uint16_mm")
    out, conf, prev = tmp_path / "o.png", tmp_path / "e.png", tmp_path / "p.png"
    assert main(["repair", "--rgb", str(rgb), "--depth", str(depth), "--out", str(out), "--weights", str(d),
                 "--save-confidence", str(conf), "--save-preview", str(prev)]) == 0
    err = read_depth(conf, "uint16_mm", validate=False)
    assert err.shape == raw.shape and (err[raw > 0] == 0).all() and (err[raw == 0] > 0).mean() > 0.99
    assert main(["complete", "--rgb", str(rgb), "--depth", str(depth), "--out", str(tmp_path / "n.png"),
                 "--weights", str(d), "--save-confidence", str(tmp_path / "e.npy")]) == 0
    assert np.allclose(np.load(tmp_path / "e.npy")[raw == 0], err[raw == 0], atol=6e-4)   # mm rounding
    from rgbd_repair.io.images import read_rgb
    from rgbd_repair.pipeline.repairer import Repairer

    bound = float(np.median(Repairer.from_pretrained(d).repair(read_rgb(rgb), raw).error_bound[raw == 0]))
    cut = tmp_path / "cut.png"
    assert main(["repair", "--rgb", str(rgb), "--depth", str(depth), "--out", str(cut), "--weights", str(d),
                 "--max-error", f"{bound:.4f}"]) == 0
    kept = read_depth(cut, "uint16_mm", validate=False)
    assert ((kept == 0) & (raw == 0)).any() and np.array_equal(kept[raw > 0], raw[raw > 0])
    assert main(["repair", "--rgb", str(rgb), "--depth", str(depth), "--out", str(tmp_path / "x.png"),
                 "--weights", str(d), "--save-confidence", str(tmp_path / "e.jpg")]) == 2
    assert not (tmp_path / "x.png").exists()


def test_yardstick_reads_the_calibration_of_a_confidence(head_repairer, tiny_dataset, tmp_path):
    from rgbd_repair.evaluation.unseen import evaluate_unseen

    d, _ = head_repairer
    (d / "settings.json").write_text('{"fallback": true}')
    try:
        evaluate_unseen(tiny_dataset, tmp_path / "u", [str(d)], None, ("tum_fr1_xyz",), ["protocol"], 2, ["nearest"],
                        progress=False)
    finally:
        (d / "settings.json").unlink()
    res = json.loads((tmp_path / "u" / "results.json").read_text())
    cal = res["calibration"][str(d)]
    assert set(cal) == {"tum_fr1_xyz", "all sources"}
    c = cal["tum_fr1_xyz"]
    assert 0 <= c["kept_5cm"] <= c["kept_20cm"] <= 1 and 0 <= c["within_20cm"] <= 1
    assert "confidence of" in (tmp_path / "u" / "results.md").read_text()
