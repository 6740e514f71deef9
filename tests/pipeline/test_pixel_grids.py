"""Super-resolution on real low-resolution input (issue 13): pixel grids, any frame size, tiles,
the size limit on what is allocated, denormals, and the guided network."""

import numpy as np
import pytest
import torch
from PIL import Image

from rgbd_repair.core.errors import RgbdError
from rgbd_repair.core.sampling import downsample, regrid, upsample, upsample_torch
from rgbd_repair.nn.super_resolution import GuidedSR, guided_inputs


@pytest.mark.parametrize("scale", [2, 3, 4, 8])
@pytest.mark.parametrize("method,pil", [("bicubic", Image.BICUBIC), ("bilinear", Image.BILINEAR),
                                        ("nearest", Image.NEAREST)])
def test_center_grid_is_pils_resize(scale, method, pil):
    rng = np.random.default_rng(scale)
    a = rng.uniform(0.5, 5.0, (40, 56)).astype(np.float32)
    h, w = 40 // scale, 56 // scale
    b = a[: h * scale, : w * scale]
    ref = np.asarray(Image.fromarray(b).resize((w, h), pil))
    np.testing.assert_allclose(downsample(b, scale, method, grid="center"), ref, atol=1e-5)
    if method != "nearest":
        up = np.asarray(Image.fromarray(ref).resize((w * scale, h * scale), pil))
        np.testing.assert_allclose(upsample(ref, scale, method, grid="center"), up, atol=1e-5)


@pytest.mark.parametrize("grid", ["center", "corner"])
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_upsample_torch_equals_numpy(grid, mode):
    x = np.random.default_rng(0).random((7, 9)).astype(np.float32)
    t = upsample_torch(torch.from_numpy(x)[None, None], 4, mode, grid)[0, 0].numpy()
    np.testing.assert_allclose(t, upsample(x, 4, mode, grid), atol=1e-5)


def test_corner_grid_samples_every_sth_pixel_and_linear_ramps_are_exact():
    a = np.add.outer(np.arange(48.0), 2 * np.arange(64.0)).astype(np.float32)
    assert np.array_equal(downsample(a, 4, "nearest", grid="corner"), a[::4, ::4])
    for grid in ("corner", "center"):
        lr = downsample(a, 4, "bilinear", grid=grid)
        up = upsample(lr, 4, "bilinear", grid)
        np.testing.assert_allclose(up[6:-6, 6:-6], a[6:-6, 6:-6], atol=1e-3)  # a ramp is reproduced inside
    centre = downsample(a, 4, "bilinear", grid="center")
    corner = regrid(centre, 4, "center", "corner")
    np.testing.assert_allclose(corner[3:-3, 3:-3], a[::4, ::4][3:9, 3:13], atol=1e-3)  # away from the border


def test_depth_holes_never_leak():
    d = np.full((16, 16), 2.0, np.float32)
    d[:8] = 0
    for grid in ("center", "corner"):
        lr = downsample(d, 4, "bicubic", depth=True, grid=grid)
        assert (lr[lr > 0] == pytest.approx(2.0)) and (lr == 0).any()


def test_guided_sr_starts_at_bicubic_and_exports():
    import onnxruntime as ort

    from rgbd_repair.nn.export import export_onnx

    net = GuidedSR(widths=(4, 8, 8), mid_blocks=1).eval()
    rgb = torch.rand(1, 3, 36, 52) * 255
    lr = torch.rand(1, 1, 9, 13) * 3 + 0.5
    x, mu = guided_inputs(rgb, lr, 4, "center")
    assert x.shape == (1, 6, 36, 52) and mu.shape == (1, 1, 1, 1)
    with torch.no_grad():
        np.testing.assert_allclose(net(x, mu).numpy(), upsample_torch(lr, 4, "bicubic", "center").numpy(), rtol=1e-5,
                                   atol=1e-5)
        for p in net.parameters():
            p.normal_(0, 0.1)
    sess = ort.InferenceSession(export_onnx("sr_guided", net), providers=["CPUExecutionProvider"])
    for h, w in ((5, 7), (11, 13)):  # sizes the export never saw, not multiples of 4
        x, mu = guided_inputs(torch.rand(1, 3, 2 * h, 2 * w) * 255, torch.rand(1, 1, h, w) + 1, 2, "corner")
        out = sess.run(None, {"x": x.numpy(), "mu": mu.numpy()})[0]
        with torch.no_grad():
            assert np.abs(out - net(x, mu).numpy()).max() < 1e-4


@pytest.fixture()
def guided_weights(tmp_path):
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    torch.manual_seed(0)
    net = GuidedSR(widths=(4, 8, 8), mid_blocks=1)
    with torch.no_grad():
        net.out.weight.normal_(0, 0.05)
    save_weights(net, tmp_path / "sr.safetensors", TrainConfig(task="sr", arch="sr_guided", model=net.config), 0, {})
    return tmp_path / "sr.safetensors"


def test_tiles_give_the_same_output_as_one_pass(guided_weights, small_frame, monkeypatch):
    import rgbd_repair.pipeline.repairer as rr
    from rgbd_repair import Repairer

    rep = Repairer.from_pretrained(guided_weights)
    assert rep.scales == [2, 4, 8]
    lr = downsample(small_frame.depth_true, 4, "bicubic", depth=True, grid="center")
    whole = rep.upsample(small_frame.rgb, lr, 4).depth
    monkeypatch.setattr(rr, "SR_TILE", 16)
    monkeypatch.setattr(rr, "SR_OVERLAP", 8)
    monkeypatch.setattr(rr, "MIN_OVERLAP_LR", 3)
    tiled = rep.upsample(small_frame.rgb, lr, 4).depth
    assert tiled.shape == whole.shape == (72, 96)
    np.testing.assert_allclose(tiled, whole, atol=1e-5)


@pytest.mark.parametrize("base", ["joint_bilateral", "joint_bilateral_taps+bicubic"])
def test_tiles_of_a_joint_bilateral_base_network_give_one_pass(small_frame, monkeypatch, base):
    """The joint bilateral base (and its taps) is computed per tile: with the tiles' overlap its
    taps (two low-resolution pixels a side) never reach a tile's edge, so tiles equal one pass."""
    import rgbd_repair.pipeline.repairer as rr
    from rgbd_repair import Repairer

    torch.manual_seed(0)
    net = GuidedSR(widths=(4, 8, 8), mid_blocks=1, base=base)
    with torch.no_grad():
        net.out.weight.normal_(0, 0.05)
        if net.pick is not None:
            net.pick.weight.normal_(0, 0.5)
    rep = Repairer(sr={4: net})
    lr = np.ascontiguousarray(small_frame.depth_true[::4, ::4])
    whole = rep.upsample(small_frame.rgb, lr, 4, grid="corner").depth
    monkeypatch.setattr(rr, "SR_TILE", 16)
    monkeypatch.setattr(rr, "SR_OVERLAP", 8)
    monkeypatch.setattr(rr, "MIN_OVERLAP_LR", 3)
    tiled = rep.upsample(small_frame.rgb, lr, 4, grid="corner").depth
    assert tiled.shape == whole.shape
    np.testing.assert_allclose(tiled, whole, atol=1e-5)


@pytest.mark.parametrize("scale, lr_width", [(2, 47), (4, 24)])
def test_mirror_averaged_super_resolution(guided_weights, small_frame, monkeypatch, scale, lr_width):
    """``sr_flip_average``: the mean of the network's output and its output on the mirrored
    input, mirrored back; mirror-equivariant exactly; the same in tiles (an odd x2 width puts
    the mirrored tiles off the strided layers' phase unless padded); the corner grid untouched."""
    import rgbd_repair.pipeline.repairer as rr
    from rgbd_repair import Repairer
    from rgbd_repair.nn.super_resolution import guided_inputs

    plain = Repairer.from_pretrained(guided_weights)
    rep = Repairer.from_pretrained(guided_weights, sr_flip_average=True)
    lr = downsample(small_frame.depth_true, scale, "bicubic", depth=True, grid="center")[:, :lr_width]
    rgb = np.ascontiguousarray(small_frame.rgb[: lr.shape[0] * scale, : lr_width * scale])
    out = rep.upsample(rgb, lr, scale).depth
    net = plain.modules[f"sr_x{scale}"]
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    x, mu = guided_inputs(t(rgb).permute(2, 0, 1)[None], t(lr)[None, None], scale, "center")
    mu = torch.full_like(mu, float(lr.mean()))
    with torch.no_grad():
        ref = 0.5 * (net(x, mu) + net(x.flip(-1), mu).flip(-1))[0, 0].clamp_min(0).numpy()
    np.testing.assert_allclose(out, ref, atol=1e-5)
    assert np.abs(out - plain.upsample(rgb, lr, scale).depth).max() > 1e-4
    mirrored = rep.upsample(np.ascontiguousarray(rgb[:, ::-1]), np.ascontiguousarray(lr[:, ::-1]), scale).depth
    np.testing.assert_allclose(mirrored[:, ::-1], out, atol=1e-6)
    corner_lr = np.ascontiguousarray(small_frame.depth_true[::scale, ::scale][:, :lr_width])
    assert np.array_equal(rep.upsample(rgb, corner_lr, scale, grid="corner").depth,
                          plain.upsample(rgb, corner_lr, scale, grid="corner").depth)
    monkeypatch.setattr(rr, "SR_TILE", 16)
    monkeypatch.setattr(rr, "SR_OVERLAP", 8)
    monkeypatch.setattr(rr, "MIN_OVERLAP_LR", 3)
    np.testing.assert_allclose(rep.upsample(rgb, lr, scale).depth, out, atol=1e-5)


@pytest.mark.parametrize("grid", ["center", "corner"])
def test_any_frame_size_gives_exactly_s_times_the_depth(guided_weights, random_weights, grid):
    from rgbd_repair import Repairer

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (139, 173, 3), dtype=np.uint8)  # a 695x555-like frame at x4: not a multiple
    for lr_shape in ((34, 43), (35, 44)):  # the depth's size rounded down and up
        lr = rng.uniform(1, 3, lr_shape).astype(np.float32)
        for weights in (guided_weights, random_weights):  # the guided network and the paper network
            out = Repairer.from_pretrained(weights).upsample(rgb, lr, 4, grid=grid)
            assert out.depth.shape == (4 * lr_shape[0], 4 * lr_shape[1]) and out.rgb.shape[:2] == out.depth.shape
            assert np.isfinite(out.depth).all() and (out.depth > 0).all()
    with pytest.raises(RgbdError, match="up to 3 pixels"):
        Repairer.from_pretrained(guided_weights).upsample(rgb, np.ones((30, 43), np.float32), 4)


def test_the_size_limit_counts_the_output(guided_weights):
    from rgbd_repair import Repairer

    rep = Repairer.from_pretrained(guided_weights)
    with pytest.raises(RgbdError, match=r"x4: 4000x3000 output\), over the 8 MP limit"):
        rep.upsample(np.zeros((3000, 4000, 3), np.uint8), np.ones((750, 1000), np.float32), 4)


def test_denormals_are_flushed_once_a_repairer_exists(random_weights):
    from rgbd_repair import Repairer

    Repairer.from_pretrained(random_weights)
    assert (torch.tensor([1e-39]) * 1.0).item() == 0.0


def test_center_grid_intrinsics():
    from rgbd_repair.core.geometry import Intrinsics

    k = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    c = k.scaled(4, "center")
    assert c.cx == pytest.approx(4 * 319.5 + 1.5) and c.fx == 2000 and c.width == 2560
    assert k.scaled(4).cx == pytest.approx(4 * 319.5)


def test_onnxruntime_backend_matches_torch_for_guided_sr(guided_weights, small_frame, tmp_path):
    from rgbd_repair import Repairer
    from rgbd_repair.cli.main import main

    lr = downsample(small_frame.depth_true, 4, "bicubic", depth=True, grid="center")
    a = Repairer.from_pretrained(guided_weights).upsample(small_frame.rgb, lr, 4).depth
    b = Repairer.from_pretrained(guided_weights, backend="onnxruntime").upsample(small_frame.rgb, lr, 4).depth
    assert np.abs(a - b).max() < 1e-4
    assert main(["export", "--model", "sr", "--scale", "4", "--weights", str(guided_weights),
                 "--out", str(tmp_path / "sr.onnx")]) == 0
