"""The networks, the Repairer cascade, the weights registry and ONNX parity."""

import numpy as np
import pytest
import torch

from rgbd_repair import Repairer, RgbdError
from rgbd_repair.classical.fills import initial_fill
from rgbd_repair.core.sampling import upsample_torch
from rgbd_repair.nn.common import count_parameters, to_rgbd
from rgbd_repair.nn.completion import CompletionNet, Refiner
from rgbd_repair.nn.export import Cascade, export_onnx
from rgbd_repair.nn.super_resolution import GuidedSR, SuperResolutionNet
from rgbd_repair.pipeline.stages import completion_step


def test_parameter_counts_beside_the_spec_tables():
    c = CompletionNet()
    counts = {"completion": count_parameters(c), "sr_x2": count_parameters(SuperResolutionNet(2)),
              "sr_x4": count_parameters(SuperResolutionNet(4)), "sr_x8": count_parameters(SuperResolutionNet(8)),
              "refiner": count_parameters(Refiner())}
    # SPEC 2: encoder 1-16-32-64-128-128 (k 7,5,3,3,3), decoder 128,64,64,16, head 1 (+ batch norm)
    convs = [(2, 16, 7), (16, 32, 5), (32, 64, 3), (64, 128, 3), (128, 128, 3),
             (256, 128, 3), (192, 64, 3), (96, 64, 3), (80, 16, 3), (18, 1, 3)]  # head: + the initial fill
    expected = sum(ci * co * k * k + co for ci, co, k in convs) + 2 * (16 + 32 + 64 + 128 + 128)
    assert counts["completion"] == expected
    assert counts["refiner"] == 0


@pytest.mark.parametrize("hw", [(97, 131), (479, 641), (1, 1), (3, 5)])
def test_completion_any_size(hw):
    for net in (CompletionNet().eval(), CompletionNet(residual=False).eval()):
        d = torch.rand(1, 1, *hw) * 3 + 0.5
        m = (torch.rand(1, 1, *hw) > 0.3).float()
        m.view(-1)[0] = 1
        with torch.no_grad():
            y = net(d * m, m)  # without a base the residual form starts from its push-pull fill
        assert y.shape == (1, 1, *hw) and torch.isfinite(y).all()


@pytest.mark.parametrize("scale", [2, 4, 8])
def test_sr_shapes_and_residual_start(scale):
    net = SuperResolutionNet(scale).eval()
    x = torch.rand(2, 4, 7, 9)
    with torch.no_grad():
        y = net(x)
    assert y.shape == (2, 4, 7 * scale, 9 * scale)
    # the residual form starts exactly at bilinear interpolation on the sampling grid
    assert torch.allclose(y, upsample_torch(x, scale, "bilinear"), atol=1e-6)
    assert SuperResolutionNet(scale, residual=False)(x).abs().max() <= 1.0


def test_hole_larger_than_the_receptive_field_is_filled(random_weights):
    rep = Repairer.from_pretrained(random_weights)
    rgb = np.zeros((200, 260, 3), np.uint8)
    depth = np.full((200, 260), 2.0, np.float32)
    depth[:, 20:250] = 0  # a 230-pixel-wide hole, wider than the encoder's reach
    out = rep.complete(rgb, depth)
    assert (out.depth > 0).all() and np.isfinite(out.depth).all()
    assert out.filled.sum() == (depth == 0).sum()


def test_measured_pixels_preserved_bit_exactly_and_deterministic(random_weights, small_frame):
    rep = Repairer.from_pretrained(random_weights)
    a = rep.complete(small_frame.rgb, small_frame.depth_raw)
    b = rep.complete(small_frame.rgb, small_frame.depth_raw)
    m = small_frame.depth_raw > 0
    assert np.array_equal(a.depth[m], small_frame.depth_raw[m])
    assert np.array_equal(a.depth, b.depth)
    r = rep.repair(small_frame.rgb, small_frame.depth_raw)
    assert np.array_equal(r.depth[m], small_frame.depth_raw[m]) and (r.depth > 0).all()
    raw = rep.complete(small_frame.rgb, small_frame.depth_raw, keep_measured=False)
    assert not np.array_equal(raw.depth[m], small_frame.depth_raw[m])


def test_upsample_keeps_measured_low_resolution_pixels(random_weights, small_frame):
    rep = Repairer.from_pretrained(random_weights)
    lr = small_frame.depth_raw[::4, ::4].copy()
    out = rep.upsample(small_frame.rgb, lr, 4, grid="corner")
    assert out.depth.shape == small_frame.depth_raw.shape and out.rgb.shape == small_frame.rgb.shape
    m = lr > 0
    assert np.array_equal(out.depth[::4, ::4][m], lr[m])
    assert out.measured is not None and np.array_equal(out.measured[::4, ::4], m) and out.measured.sum() == m.sum()
    centre = rep.upsample(small_frame.rgb, lr, 4)  # the default grid: a block average, nothing put back
    assert centre.measured is None and centre.depth.shape == out.depth.shape
    rep2 = rep.repair(small_frame.rgb[::4, ::4].copy(), lr, scale=4)
    assert rep2.depth.shape == small_frame.depth_raw.shape and rep2.rgb.dtype == np.uint8
    with pytest.raises(RgbdError, match="must be 96x72"):
        rep.upsample(small_frame.rgb[:68], lr, 4)
    near = rep.upsample(small_frame.rgb[:70, :95], lr, 4)  # within scale-1 pixels: edge-extended
    assert near.depth.shape == (72, 96) and near.rgb.shape == (72, 96, 3)
    with pytest.raises(RgbdError, match="no super-resolution x2"):
        rep.upsample(small_frame.rgb, small_frame.depth_raw[::2, ::2].copy(), 2)


def test_repairer_rejects_bad_arrays(random_weights):
    rep = Repairer.from_pretrained(random_weights)
    rgb = np.zeros((4, 5, 3), np.uint8)
    with pytest.raises(RgbdError, match="float32"):
        rep.complete(rgb, np.ones((4, 5), np.float64))
    with pytest.raises(RgbdError, match="no valid pixel"):
        rep.complete(rgb, np.zeros((4, 5), np.float32))
    with pytest.raises(RgbdError, match="depth is 6x4 but colour"):
        rep.complete(rgb, np.ones((4, 6), np.float32))
    with pytest.raises(RgbdError, match="NaN"):
        rep.complete(rgb, np.full((4, 5), np.nan, np.float32))


def test_unknown_weights_name_is_clear():
    with pytest.raises(RgbdError, match="no shipped weights named 'nope'"):
        Repairer.from_pretrained("nope")


def test_registry_entries_match_their_files():
    from rgbd_repair.nn.weights import registry, sha256_of

    for name, ws in registry().items():
        for wf in ws.files.values():
            assert wf.path.is_file(), (name, wf.filename)
            assert wf.path.stat().st_size == wf.size_bytes
            assert sha256_of(wf.path) == wf.sha256
        assert Repairer.from_pretrained(name).modules["completion"] is not None


def test_weight_sets_load_with_their_settings(small_frame):
    default = Repairer.from_pretrained("default")  # completion on every 2nd pixel, chosen on validation
    # v14: the network samples every 2nd pixel of a 640x480 frame itself (completion_scale 1)
    assert default.completion_scale == 1 and default.modules["completion"].step == 2
    assert default.completion_grid((480, 640)) == 2 and default.completion_grid((240, 320)) == 1
    assert default.modules["refiner"].config["window"] == 9
    assert default.scales == [2, 4, 8]
    # v16: every-s-th-pixel input goes to a network correcting joint bilateral upsampling
    assert default.modules["sr_x4"].base == "bicubic"
    assert default.modules["sr_x4_corner"].base == "joint_bilateral_taps+bicubic"  # v19: picks joint bilateral taps
    assert default.modules["sr_x4_corner"].config["mid_blocks"] == 6  # v17
    rep = Repairer.from_pretrained("realtime")
    assert rep.modules["refiner"].config["window"] == 3 and rep.scales == [2, 4]
    # v12: the network samples every 4th pixel of a 640x480 frame itself (completion_scale 1)
    assert rep.completion_scale == 1 and rep.modules["completion"].step == 4
    assert rep.completion_grid((480, 640)) == 4 and rep.completion_grid((240, 320)) == 2
    assert rep.modules["completion"] is not None
    assert all(type(rep.modules[k]) is GuidedSR for k in ("sr_x2", "sr_x4"))  # GuidedSR-lite, both grids
    assert rep.modules["sr_x4"].config["widths"] == [8, 16, 32]
    assert rep.modules["sr_x4_corner"].base == "joint_bilateral+bicubic"  # v14
    out = rep.repair(small_frame.rgb, small_frame.depth_raw)
    m = small_frame.depth_raw > 0
    assert np.array_equal(out.depth[m], small_frame.depth_raw[m]) and (out.depth > 0).all()
    up = rep.upsample(small_frame.rgb, small_frame.depth_raw[::2, ::2].copy(), 2)
    assert up.depth.shape == small_frame.depth_raw.shape


def _ort(data):
    import onnxruntime as ort

    return ort.InferenceSession(data, providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("kind", ["completion", "refiner", "sr", "cascade"])
def test_onnx_matches_torch_at_untraced_sizes(kind, random_weights):
    from rgbd_repair.nn.weights import load_module

    comp = load_module(random_weights / "completion.safetensors")
    sr = load_module(random_weights / "sr_x4.safetensors")
    with torch.no_grad():  # make the residual branch non-trivial
        sr.out.weight.normal_(0, 0.05)
    model = {"completion": comp, "refiner": Refiner(), "sr": sr, "cascade": Cascade(comp, Refiner(), sr)}[kind]
    sess = _ort(export_onnx(kind, model))
    for h, w in ((37, 53), (44, 72)):
        d = torch.rand(1, 1, h, w) * 3 + 0.5
        d[torch.rand_like(d) < 0.3] = 0
        rgb = torch.rand(1, 3, h, w) * 255
        base = torch.from_numpy(initial_fill(d[0, 0].numpy()))[None, None]
        if kind == "completion":
            feeds = {"depth": d, "mask": (d > 0).float(), "base": base}
        elif kind == "sr":
            feeds = {"rgbd": to_rgbd(rgb, d), "base": upsample_torch(to_rgbd(rgb, d), 4, "bilinear") + 0.01}
        elif kind == "refiner":
            feeds = {"depth": d, "rgb": rgb}
        else:
            feeds = {"depth": d, "rgb": rgb, "base": base}
        out = sess.run(None, {k: v.numpy() for k, v in feeds.items()})
        with torch.no_grad():
            ref = model(*feeds.values())
        ref = ref if isinstance(ref, tuple) else (ref,)
        for o, r in zip(out, ref):
            assert o.shape == tuple(r.shape)
            assert np.abs(o - r.numpy()).max() < 1e-4


def test_onnxruntime_backend_matches_torch(random_weights, small_frame):
    a = Repairer.from_pretrained(random_weights).repair(small_frame.rgb, small_frame.depth_raw)
    b = Repairer.from_pretrained(random_weights, backend="onnxruntime").repair(small_frame.rgb, small_frame.depth_raw)
    assert np.abs(a.depth - b.depth).max() < 1e-4


@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (37, 53), (72, 96)])
def test_completion_on_a_coarser_grid_keeps_measured_pixels(random_weights, small_frame, hw):
    rgb, depth = small_frame.rgb[: hw[0], : hw[1]].copy(), small_frame.depth_raw[: hw[0], : hw[1]].copy()
    depth.flat[0] = 1.5  # at least one measured pixel
    full = Repairer.from_pretrained(random_weights)
    coarse = Repairer.from_pretrained(random_weights)
    coarse.completion_scale, coarse.completion_reference = 4, None  # every 4th pixel even of a small frame
    for rep in (full, coarse):
        out = rep.repair(rgb, depth)
        m = depth > 0
        assert out.depth.shape == depth.shape and np.isfinite(out.depth).all() and (out.depth > 0).all()
        assert np.array_equal(out.depth[m], depth[m])
    with pytest.raises(RgbdError, match="completion_scale"):
        Repairer(completion_scale=3)


@pytest.mark.parametrize("shape, scale, step", [
    ((480, 640), 4, 4), ((1080, 1920), 4, 4), ((384, 512), 4, 4), ((300, 400), 4, 2), ((240, 320), 4, 2),
    ((120, 160), 4, 1), ((1, 1), 4, 1), ((240, 320), 2, 1), ((480, 640), 2, 2), ((240, 320), 1, 1)])
def test_completion_step_keeps_the_grid_density_of_a_640x480_frame(shape, scale, step):
    assert completion_step(shape, scale) == step
    assert completion_step(shape, scale, None) == scale


def test_small_frames_and_low_resolution_input_are_completed_on_a_finer_grid(random_weights, small_frame):
    """``completion_scale`` 4 on a 96x72 frame (and on its x4 input for upsampling) completes
    every pixel: bit-identical to ``completion_scale`` 1; ``completion_reference=None`` keeps
    every 4th pixel."""
    lr = small_frame.depth_raw[::4, ::4].copy()
    lr[2:6, 3:9] = 0  # holes in the low-resolution input
    full = Repairer.from_pretrained(random_weights)
    coarse = Repairer.from_pretrained(random_weights, completion_scale=4)
    forced = Repairer.from_pretrained(random_weights, completion_scale=4, completion_reference=None)
    a, b, c = (r.repair(small_frame.rgb, small_frame.depth_raw).depth for r in (full, coarse, forced))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    up = [r.upsample(small_frame.rgb, lr, 4, grid="corner").depth for r in (full, coarse)]
    assert np.array_equal(up[0], up[1])


@pytest.mark.parametrize("completion_scale", [1, 4])
def test_determinism_bit_identical_runs_and_backends_within_tolerance(completion_scale, random_weights, small_frame):
    """Same input, weights and thread count: bit-identical output, from one Repairer called twice
    and from two Repairers. torch against onnxruntime: within 1e-4 m (different kernels sum
    in different orders; measured differences are about 1e-6 m)."""
    rgb, depth = small_frame.rgb, small_frame.depth_raw

    def load(backend="torch"):
        rep = Repairer.from_pretrained(random_weights, backend=backend)
        rep.completion_scale, rep.completion_reference = completion_scale, None
        return rep

    rep = load()
    first = rep.repair(rgb, depth, scale=4)
    again = rep.repair(rgb, depth, scale=4)
    other = load().repair(rgb, depth, scale=4)
    assert np.array_equal(first.depth, again.depth) and np.array_equal(first.depth, other.depth)
    assert np.array_equal(first.rgb, other.rgb) and np.array_equal(first.filled, other.filled)
    ort = load("onnxruntime").repair(rgb, depth, scale=4)
    assert np.abs(ort.depth - first.depth).max() < 1e-4
    assert np.array_equal(ort.filled, first.filled)


@pytest.mark.parametrize("scale", [2, 4])
def test_fast_guided_sr_starts_at_its_base_and_exports(scale):
    from rgbd_repair.nn.super_resolution import FastGuidedSR

    net = FastGuidedSR(scale, channels=8, layers=3).eval()
    x = torch.rand(1, 4, 7, 9)
    base = torch.rand(1, 4, 7 * scale, 9 * scale)
    with torch.no_grad():
        assert torch.equal(net(x, base), base)  # untrained: the joint bilateral start, unchanged
        assert torch.allclose(net(x), upsample_torch(x, scale, "bilinear"))
        for p in net.parameters():
            p.normal_(0, 0.1)
        y = net(x, base)
    assert y.shape == base.shape and torch.equal(y[:, :3], base[:, :3]) and not torch.equal(y, base)
    sess = _ort(export_onnx("sr", net))
    for h, w in ((5, 6), (11, 13)):
        x, base = torch.rand(1, 4, h, w), torch.rand(1, 4, h * scale, w * scale)
        out = sess.run(None, {"rgbd": x.numpy(), "base": base.numpy()})[0]
        with torch.no_grad():
            assert np.abs(out - net(x, base).numpy()).max() < 1e-5


def test_flip_average_runs_the_mirrored_frame_and_keeps_measured_pixels(random_weights, small_frame):
    """flip_average: a second network run on the mirrored inputs (mask, depth, colour, initial
    fill), its estimate mirrored back and averaged with the first; measured pixels are kept."""
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    rep = Repairer.from_pretrained(random_weights, flip_average=True)
    calls, outs = [], []
    runner = rep._runner("completion")

    def spy(*a):
        calls.append(a)
        outs.append(runner(*a))
        return outs[-1]

    rep._runners["completion"] = spy
    out = rep.complete(rgb, depth, keep_measured=False)
    assert len(calls) == 2
    for a, b in zip(*calls):
        assert np.array_equal(b, a[..., ::-1])  # the second run sees the mirrored inputs
    avg = 0.5 * (outs[0][0, 0] + outs[1][0, 0][:, ::-1])
    m = depth > 0
    floor = 0.9 * np.percentile(depth[m], 1)
    assert np.allclose(out.depth, np.maximum(avg, floor), atol=1e-6)
    kept = rep.complete(rgb, depth)
    assert np.array_equal(kept.depth[m], depth[m]) and (kept.depth > 0).all()


def test_torch_runner_lays_weights_out_channels_last_and_matches_the_module(random_weights, small_frame):
    """The PyTorch runner converts a network's convolution weights to channels-last (faster
    oneDNN convolutions) without changing its output beyond float rounding, and returns a
    C-contiguous array."""
    import copy

    rep = Repairer.from_pretrained(random_weights)
    net = rep.modules["completion"]
    plain = copy.deepcopy(net).eval()
    depth = small_frame.depth_raw
    m = (depth > 0).astype(np.float32)
    arrays = [a[None, None].astype(np.float32) for a in (depth * m, m, initial_fill(depth, net.fill))]
    got = rep._runner("completion")(*arrays)
    convs = [p for p in net.parameters() if p.ndim == 4]
    assert convs and all(p.is_contiguous(memory_format=torch.channels_last) for p in convs)
    assert not all(p.is_contiguous() for p in convs)  # the layout really changed
    with torch.no_grad():
        want = plain(*(torch.from_numpy(a) for a in arrays)).numpy()
    assert got.flags.c_contiguous and np.allclose(got, want, atol=1e-5)


def test_refiner_is_not_run_where_every_pixel_is_kept(random_weights, small_frame):
    """A frame without holes: the refiner's output would be discarded (measured pixels are
    kept), so it is not computed; the depth comes back unchanged."""
    rep = Repairer.from_pretrained(random_weights)
    rep._runners["refiner"] = lambda *a: pytest.fail("the refiner ran on a frame with nothing to refine")
    dense = small_frame.depth_true
    assert (dense > 0).all()
    for out in (rep.repair(small_frame.rgb, dense), rep.refine(small_frame.rgb, dense)):
        assert np.array_equal(out.depth, dense) and not out.filled.any()


def _save_sr(net, path) -> None:
    """Save a GuidedSR as a training run does (its configuration in the file's metadata)."""
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    save_weights(net, path, TrainConfig(task="sr", arch="sr_guided", model=net.config), 0, {})


def test_a_corner_grid_network_serves_corner_input_only(tmp_path, small_frame):
    """A weight folder with a GuidedSR for both grids and one trained on the corner grid only
    (``sr_grid`` ``corner`` in its config): corner-grid input goes to the second, center-grid
    input to the first, at every scale; module names parse back to (scale, grid)."""
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.nn.weights import load_module, parse_sr_key, sr_key
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    assert parse_sr_key(sr_key(4)) == (4, "center") and parse_sr_key(sr_key(2, "corner")) == (2, "corner")
    assert parse_sr_key("completion") is None and parse_sr_key("sr_x4_edge") is None
    for name, grid, seed in (("both", "both", 0), ("corner", "corner", 1)):
        torch.manual_seed(seed)
        net = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1)
        torch.nn.init.normal_(net.out.weight, std=0.1)  # not the bicubic start: the two differ
        save_weights(net, tmp_path / f"{name}.safetensors",
                     TrainConfig(task="sr", arch="sr_guided", sr_grid=grid, model=net.config), 0, {})
    rep = Repairer.from_pretrained(tmp_path)
    assert rep.scales == [2, 4, 8] and rep.modules["sr_x4_corner"] is not rep.modules["sr_x4"]
    lr = small_frame.depth_raw[::4, ::4].copy()
    lr[lr == 0] = 1.0
    alone = {g: Repairer(sr={4: load_module(tmp_path / f"{n}.safetensors")}) for g, n in (("center", "both"), ("corner", "corner"))}
    for grid in ("center", "corner"):
        got = rep.upsample(small_frame.rgb, lr, 4, grid=grid).depth
        assert np.array_equal(got, alone[grid].upsample(small_frame.rgb, lr, 4, grid=grid).depth)
    other = alone["center"].upsample(small_frame.rgb, lr, 4, grid="corner").depth  # the both-grids network
    assert not np.array_equal(rep.upsample(small_frame.rgb, lr, 4, grid="corner").depth, other)
    with pytest.raises(RgbdError, match="needs the x4 network for the center grid"):
        Repairer(sr_corner={4: rep.modules["sr_x4_corner"]})


def test_joint_bilateral_base_network_in_the_repairer_and_from_a_bicubic_file(tmp_path, small_frame):
    """A GuidedSR on the ``joint_bilateral`` base: untrained, the Repairer's x4 output on
    every-4th-pixel input is joint bilateral upsampling (measured pixels put back); started by
    ``init_from`` from a bicubic-base file it keeps that file's layers but its last, which starts
    at zero, so it too starts at its new base; saved and loaded, it keeps its base."""
    from rgbd_repair.classical.upsampling import joint_bilateral_upsample
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.nn.weights import load_module
    from rgbd_repair.training.config import init_from

    lr = small_frame.depth_raw[::4, ::4].copy()
    lr[lr == 0] = 1.0
    jbu = joint_bilateral_upsample(small_frame.rgb, lr, 4, "corner")
    torch.manual_seed(0)
    bic = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1)
    torch.nn.init.normal_(bic.out.weight, std=0.1)
    _save_sr(bic, tmp_path / "bic.safetensors")
    net = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base="joint_bilateral")
    assert sorted(init_from(net, "sr_guided", tmp_path / "bic.safetensors")) == ["out.bias", "out.weight"]
    assert torch.equal(net.in0.weight, bic.in0.weight) and not net.out.weight.any()
    got = Repairer(sr={4: net}).upsample(small_frame.rgb, lr, 4, grid="corner").depth
    m = np.zeros_like(got, bool)
    m[::4, ::4] = True
    np.testing.assert_allclose(got[~m], jbu[~m], rtol=1e-5, atol=1e-5)
    assert np.array_equal(got[m], lr.ravel())
    torch.nn.init.normal_(net.out.weight, std=0.1)  # trained or not, ONNX Runtime builds the same input
    ort = Repairer(sr={4: net}, backend="onnxruntime").upsample(small_frame.rgb, lr, 4, grid="corner").depth
    np.testing.assert_allclose(ort, Repairer(sr={4: net}).upsample(small_frame.rgb, lr, 4, grid="corner").depth, atol=1e-4)
    import onnx

    props = {p.key: p.value for p in onnx.load_from_string(export_onnx("sr_guided", net)).metadata_props}
    assert props["base"] == "joint_bilateral"
    _save_sr(net, tmp_path / "jbu.safetensors")
    assert load_module(tmp_path / "jbu.safetensors").base == "joint_bilateral"
    with pytest.raises(ValueError, match="unknown super-resolution base"):
        build_model("sr_guided", base="bilinear")


def test_joint_bilateral_with_bicubic_base_adds_a_channel_that_starts_ignored(tmp_path, small_frame):
    """Base ``joint_bilateral+bicubic``: the network corrects joint bilateral upsampling and
    also sees the bicubic depth as a seventh input channel (in the relative units of the others).
    Started by ``init_from`` from a ``joint_bilateral`` file, the first layer's weights for that
    channel start at zero and the last layer is kept, so it computes exactly what the file's
    network did; the Repairer (both backends) and a saved file carry the base."""
    from rgbd_repair.core.sampling import upsample_torch
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.nn.super_resolution import guided_inputs, sr_input_channels
    from rgbd_repair.nn.weights import load_module
    from rgbd_repair.training.config import init_from

    assert [sr_input_channels(b) for b in ("bicubic", "joint_bilateral", "joint_bilateral+bicubic")] == [6, 6, 7]
    rgb = torch.rand(2, 3, 40, 56) * 255
    lr = torch.rand(2, 1, 10, 14) + 1.0
    x6, mu = guided_inputs(rgb, lr, 4, "corner", base="joint_bilateral")
    x7, mu7 = guided_inputs(rgb, lr, 4, "corner", base="joint_bilateral+bicubic")
    assert x7.shape == (2, 7, 40, 56) and torch.equal(x7[:, :6], x6) and torch.equal(mu, mu7)
    torch.testing.assert_close(mu * (1 + 0.1 * x7[:, 6:7]), upsample_torch(lr, 4, "bicubic", "corner"))
    torch.manual_seed(0)
    jbu = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base="joint_bilateral").eval()
    for p in jbu.parameters():
        torch.nn.init.normal_(p, std=0.1)
    _save_sr(jbu, tmp_path / "jbu.safetensors")
    net = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base="joint_bilateral+bicubic").eval()
    assert init_from(net, "sr_guided", tmp_path / "jbu.safetensors") == ["in0.weight"]
    assert not net.in0.weight[:, 6].any() and torch.equal(net.in0.weight[:, :6], jbu.in0.weight)
    with torch.no_grad():
        torch.testing.assert_close(net(x7, mu7), jbu(x6, mu), rtol=0, atol=0)
    d = small_frame.depth_raw[::4, ::4].copy()
    d[d == 0] = 1.0
    torch.nn.init.normal_(net.in0.weight, std=0.1)  # the new channel used
    got = Repairer(sr={4: net}).upsample(small_frame.rgb, d, 4, grid="corner").depth
    assert not np.array_equal(got, Repairer(sr={4: jbu}).upsample(small_frame.rgb, d, 4, grid="corner").depth)
    ort = Repairer(sr={4: net}, backend="onnxruntime").upsample(small_frame.rgb, d, 4, grid="corner").depth
    np.testing.assert_allclose(ort, got, atol=1e-4)
    _save_sr(net, tmp_path / "both.safetensors")
    assert load_module(tmp_path / "both.safetensors").base == "joint_bilateral+bicubic"
    with pytest.raises(RgbdError, match="input channels"):  # a file cannot lose channels
        init_from(build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1), "sr_guided", tmp_path / "both.safetensors")


def test_joint_bilateral_taps_base_starts_as_its_file_and_picks_samples(tmp_path, small_frame):
    """Base ``joint_bilateral_taps+bicubic``: the input adds joint bilateral upsampling's 16 tap
    values (relative units) and weights; the ``pick`` head starts at zero, so started by
    ``init_from`` from a ``joint_bilateral+bicubic`` file the network computes exactly what the
    file's did; a large logit on one tap makes the start that tap's low-resolution sample;
    gradients reach the head; the Repairer (both backends) and a saved file carry the base."""
    from rgbd_repair.core.sampling import joint_bilateral_taps
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.nn.super_resolution import guided_inputs, sr_input_channels, sr_seen_channels
    from rgbd_repair.nn.weights import load_module
    from rgbd_repair.training.config import init_from

    base = "joint_bilateral_taps+bicubic"
    assert (sr_seen_channels(base), sr_input_channels(base)) == (7, 39)
    rgb = torch.rand(2, 3, 40, 56) * 255
    lr = torch.rand(2, 1, 10, 14) + 1.0
    x7, mu = guided_inputs(rgb, lr, 4, "corner", base="joint_bilateral+bicubic")
    x, mu39 = guided_inputs(rgb, lr, 4, "corner", base=base)
    assert x.shape == (2, 39, 40, 56) and torch.equal(mu, mu39)
    # the joint bilateral channel comes from the taps there: the same up to the order of the sums
    torch.testing.assert_close(x[:, :7], x7, rtol=0, atol=1e-4)
    values, weights = joint_bilateral_taps(lr, rgb, 4, "corner")
    torch.testing.assert_close(mu * (1 + 0.1 * x[:, 7:23]), values)
    assert torch.equal(x[:, 23:], weights)
    torch.manual_seed(0)
    old = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base="joint_bilateral+bicubic").eval()
    for p in old.parameters():
        torch.nn.init.normal_(p, std=0.1)
    _save_sr(old, tmp_path / "old.safetensors")
    net = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base=base).eval()
    assert sorted(init_from(net, "sr_guided", tmp_path / "old.safetensors")) == ["pick.bias", "pick.weight"]
    with torch.no_grad():
        torch.testing.assert_close(net(x, mu), old(x7, mu), rtol=0, atol=2e-5)
        net.out.weight.zero_()
        net.out.bias.zero_()
        net.pick.bias[5] = 80.0  # tap 5: d = (0, 0), the sample floor(Y/4), floor(X/4)
        xs, mus = guided_inputs(torch.full_like(rgb, 128.0), lr, 4, "corner", base=base)  # no tap weighs 0
        np.testing.assert_allclose(net(xs, mus).numpy(), lr.repeat_interleave(4, 2).repeat_interleave(4, 3).numpy(),
                                   rtol=1e-5)
        net.pick.bias.zero_()
    torch.nn.init.normal_(net.out.weight, std=0.1)
    loss = (net(x, mu) - 2.0).square().mean()
    loss.backward()
    assert net.pick.weight.grad.abs().sum() > 0
    with torch.no_grad():
        torch.nn.init.normal_(net.pick.weight, std=0.1)
    d = small_frame.depth_raw[::4, ::4].copy()
    d[d == 0] = 1.0
    got = Repairer(sr={4: net}).upsample(small_frame.rgb, d, 4, grid="corner").depth
    assert np.isfinite(got).all()
    ort = Repairer(sr={4: net}, backend="onnxruntime").upsample(small_frame.rgb, d, 4, grid="corner").depth
    np.testing.assert_allclose(ort, got, atol=1e-4)
    _save_sr(net, tmp_path / "taps.safetensors")
    again = load_module(tmp_path / "taps.safetensors")
    assert again.base == base and torch.equal(again.pick.weight, net.pick.weight)


def test_fine_blocks_start_as_their_file_and_learn(tmp_path, small_frame):
    """``fine_blocks``: full-resolution residual blocks whose last convolution starts at zero.
    Started by ``init_from`` from a file without them, the network computes exactly what the
    file's did, and the blocks keep their own first convolution (all-zero blocks would get no
    gradient): after one step both convolutions of each block have moved. The configuration
    survives save/load, and the ONNX Runtime backend agrees with torch."""
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.nn.super_resolution import guided_inputs
    from rgbd_repair.nn.weights import load_module
    from rgbd_repair.training.config import init_from

    base = "joint_bilateral_taps+bicubic"
    rgb = torch.rand(2, 3, 40, 56) * 255
    lr = torch.rand(2, 1, 10, 14) + 1.0
    x, mu = guided_inputs(rgb, lr, 4, "corner", base=base)
    torch.manual_seed(0)
    old = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base=base).eval()
    for p in old.parameters():
        torch.nn.init.normal_(p, std=0.1)
    _save_sr(old, tmp_path / "old.safetensors")
    net = build_model("sr_guided", widths=[8, 8, 8], mid_blocks=1, base=base, fine_blocks=2)
    first = [b[0].weight.detach().clone() for b in net.fine]
    assert init_from(net, "sr_guided", tmp_path / "old.safetensors") == []
    assert all(torch.equal(b[0].weight, w) and w.abs().sum() > 0 for b, w in zip(net.fine, first))
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(net(x, mu), old(x, mu), rtol=0, atol=1e-6)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for _ in range(2):  # the first step moves the last convolutions, the second the first ones
        opt.zero_grad()
        (net(x, mu) - 2.0).square().mean().backward()
        opt.step()
    assert all(not torch.equal(b[0].weight, w) and b[2].weight.abs().sum() > 0 for b, w in zip(net.fine, first))
    _save_sr(net, tmp_path / "fine.safetensors")
    again = load_module(tmp_path / "fine.safetensors")
    assert again.config["fine_blocks"] == 2 and torch.equal(again.fine[1][2].weight, net.fine[1][2].weight)
    d = small_frame.depth_raw[::4, ::4].copy()
    d[d == 0] = 1.0
    got = Repairer(sr={4: again}).upsample(small_frame.rgb, d, 4, grid="corner").depth
    ort = Repairer(sr={4: again}, backend="onnxruntime").upsample(small_frame.rgb, d, 4, grid="corner").depth
    np.testing.assert_allclose(ort, got, atol=1e-4)
