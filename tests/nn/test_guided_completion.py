"""GuidedCompletion (the colour-guided completion network): its fill, sizes, units, gradients,
export, the Repairer around it, and its training pairs."""

import numpy as np
import onnxruntime as ort
import pytest
import torch

from rgbd_repair import Repairer, RgbdError
from rgbd_repair.classical.fills import initial_fill
from rgbd_repair.classical.pushpull import push_pull_fill
from rgbd_repair.data.augment import border_band_holes, completion_holes, photometric_jitter, zoom_frame
from rgbd_repair.data.holes import HoleGenerator
from rgbd_repair.data.pairs import GuidedCompletionPairs
from rgbd_repair.data.sources import FrameStore, completion_frames
from rgbd_repair.nn.completion import GuidedCompletion, Refiner
from rgbd_repair.nn.export import Cascade, export_onnx
from rgbd_repair.training.config import TrainConfig
from rgbd_repair.training.loop import save_weights
from rgbd_repair.training.validators import CompletionValidator
from tests.support import shared_data_or_skip


def _inputs(h, w, seed=0, holes=0.3):
    """depth (0 in holes), mask, colour and the nearest fill, as the Repairer passes them."""
    g = torch.Generator().manual_seed(seed)
    d = torch.rand(1, 1, h, w, generator=g) * 3 + 0.5
    m = (torch.rand(1, 1, h, w, generator=g) > holes).float()
    m.view(-1)[0] = 1.0
    base = torch.from_numpy(initial_fill((d * m)[0, 0].numpy(), "nearest"))[None, None]
    return d * m, m, torch.rand(1, 3, h, w, generator=g) * 255, base


def _random(seed=0, **kw):
    torch.manual_seed(seed)
    net = GuidedCompletion(**kw).eval()
    with torch.no_grad():
        net.out.weight.normal_(0, 0.05)
    return net


@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (37, 53), (48, 64)])
def test_untrained_network_returns_its_base_at_any_size(hw):
    d, m, rgb, base = _inputs(*hw)
    with torch.no_grad():
        out = GuidedCompletion()(d, m, rgb, base)
    assert out.shape == d.shape
    np.testing.assert_allclose(out.numpy(), base.numpy(), rtol=1e-5, atol=1e-5)
    assert torch.equal(base[m > 0], d[m > 0])


def test_push_pull_input_fills_every_pixel_and_keeps_measured_ones():
    d, m, _, _ = _inputs(37, 53, holes=0.9)
    pp = push_pull_fill(d, m)
    assert (pp > 0).all() and torch.allclose(pp[m > 0], d[m > 0])


def test_depth_units_scale_the_output_exactly():
    """Relative units inside: the same scene twice as far gives exactly twice the depth."""
    net = _random(widths=(4, 8, 8, 8, 8), mid_blocks=1)
    d, m, rgb, base = _inputs(37, 53)
    with torch.no_grad():
        a, b = net(d, m, rgb, base), net(2.0 * d, m, rgb, 2.0 * base)
    np.testing.assert_allclose(b.numpy(), 2.0 * a.numpy(), rtol=1e-4, atol=1e-5)


def test_gradients_match_finite_differences():
    net = _random(widths=(2, 2, 2, 2, 2), mid_blocks=1).double()
    d, m, rgb, base = (t.double() for t in _inputs(16, 16))
    d.requires_grad_(True)
    base.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, b: net(x * m, m, rgb, b), (d, base), eps=1e-6, atol=1e-4)


def test_onnx_matches_torch_at_untraced_sizes():
    net = _random(widths=(4, 8, 8, 8, 8), mid_blocks=1)
    sess = ort.InferenceSession(export_onnx("completion_guided", net), providers=["CPUExecutionProvider"])
    casc = Cascade(net, Refiner())
    csess = ort.InferenceSession(export_onnx("cascade", casc), providers=["CPUExecutionProvider"])
    assert [i.name for i in csess.get_inputs()] == ["depth", "rgb", "base"]
    for h, w in ((37, 53), (80, 120)):
        d, m, rgb, base = _inputs(h, w, seed=h)
        out = sess.run(None, {"depth": d.numpy(), "mask": m.numpy(), "rgb": rgb.numpy(), "base": base.numpy()})[0]
        cout = csess.run(None, {"depth": d.numpy(), "rgb": rgb.numpy(), "base": base.numpy()})[0]
        with torch.no_grad():
            assert np.abs(out - net(d, m, rgb, base).numpy()).max() < 1e-4
            assert np.abs(cout - casc(d, rgb, base).numpy()).max() < 1e-4


def _block_net(seed=0, trained_additions=True):
    """A step-4 network with a random trunk; stem and head random too or at their zero start."""
    net = _random(seed, widths=(4, 8, 8, 8, 8), mid_blocks=1, step=4)
    if trained_additions:
        with torch.no_grad():
            net.stem.weight.normal_(0, 0.05)
            net.head.weight.normal_(0, 0.05)
    return net


@pytest.mark.parametrize("hw", [(1, 1), (5, 7), (37, 53), (64, 96)])
def test_block_network_starts_as_its_trunk_on_every_4th_pixel(hw, small_frame):
    """Stem and head at zero: the step-4 network through the Repairer equals its trunk run by the
    Repairer on every 4th pixel (completion_scale 4), up to the mean depth taken over every
    measured pixel instead of the grid's."""
    net = _block_net(trained_additions=False)
    trunk = GuidedCompletion(widths=(4, 8, 8, 8, 8), mid_blocks=1).eval()
    trunk.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith(("stem", "head"))})
    rgb, depth = small_frame.rgb[: hw[0], : hw[1]].copy(), small_frame.depth_raw[: hw[0], : hw[1]].copy()
    depth.flat[0] = 1.5
    a = Repairer(net, completion_reference=None).complete(rgb, depth).depth  # every 4th pixel at any size
    b = Repairer(trunk, completion_scale=4, completion_reference=None).complete(rgb, depth).depth
    assert a.shape == depth.shape and np.isfinite(a).all()
    grid = depth[::4, ::4]
    if (grid > 0).all() or abs(grid[grid > 0].mean() - depth[depth > 0].mean()) < 1e-6:
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    else:  # relative units of another mean: the same fill to within a fraction of a percent
        assert np.abs(a - b).max() < 0.01 * float(depth.max())


@pytest.mark.parametrize("hw", [(1, 1), (6, 9), (37, 53)])
def test_block_network_sizes_units_and_backends(hw):
    net = _block_net()
    d, m, rgb, _ = _inputs(*hw)
    base = torch.from_numpy(initial_fill(d[0, 0, ::4, ::4].numpy().copy(), "nearest"))[None, None]
    with torch.no_grad():
        out, far = net(d, m, rgb, base), net(2.0 * d, m, rgb, 2.0 * base)
    assert out.shape == d.shape and torch.isfinite(out).all()
    np.testing.assert_allclose(far.numpy(), 2.0 * out.numpy(), rtol=1e-4, atol=1e-5)
    sess = ort.InferenceSession(export_onnx("completion_guided", net), providers=["CPUExecutionProvider"])
    got = sess.run(None, {"depth": d.numpy(), "mask": m.numpy(), "rgb": rgb.numpy(), "base": base.numpy()})[0]
    assert np.abs(got - out.numpy()).max() < 1e-4
    casc = Cascade(net, Refiner(3))
    csess = ort.InferenceSession(export_onnx("cascade", casc), providers=["CPUExecutionProvider"])
    got = csess.run(None, {"depth": d.numpy(), "rgb": rgb.numpy(), "base": base.numpy()})[0]
    with torch.no_grad():
        assert np.abs(got - casc(d, rgb, base).numpy()).max() < 1e-4


@pytest.mark.parametrize("hw", [(8, 12), (37, 53)])
def test_block_network_stem_and_head_match_their_layers(hw):
    """stem_features and head_blocks are the stem and head layers written per input: compare
    with the layers applied to the stacked, padded full-resolution channels."""
    net = _block_net()
    d, m, rgb, _ = _inputs(*hw)
    mu = torch.tensor(2.0).view(1, 1, 1, 1)
    rel = torch.where(m > 0, (d - mu) / (0.1 * mu), torch.zeros_like(d))
    full = torch.cat([rgb / 255.0, m, rel], 1)
    full = torch.nn.functional.pad(full, (0, (-hw[1]) % 4, 0, (-hw[0]) % 4), mode="replicate")
    g = torch.randn(1, 4, 5, 7)
    with torch.no_grad():
        torch.testing.assert_close(net.stem_features(d, m, rgb, mu), net.stem(full), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(net.head_blocks(g), net.head(g), rtol=1e-5, atol=1e-6)


def test_block_network_sees_full_resolution_pixels_off_its_grid():
    net = _block_net()
    d, m, rgb, _ = _inputs(32, 48)
    base = torch.from_numpy(initial_fill(d[0, 0, ::4, ::4].numpy().copy(), "nearest"))[None, None]
    d2 = d.clone()
    d2[..., 1::4, 1::4] *= 1.2  # change only pixels that are not on the grid
    rgb2 = rgb.clone()
    rgb2[..., 2::4, 3::4] = 255 - rgb2[..., 2::4, 3::4]
    with torch.no_grad():
        out = net(d, m, rgb, base)
        assert (net(d2, m, rgb, base) - out).abs().max() > 1e-4
        assert (net(d, m, rgb2, base) - out).abs().max() > 1e-4


@pytest.mark.parametrize("hw", [(60, 80), (120, 160)])
def test_block_network_runs_its_trunk_alone_on_the_finer_grid_of_a_small_frame(hw, small_frame):
    """160x120 and smaller have a finer grid than every 4th pixel (departure 21): there the
    network's trunk runs alone, as a step-1 network with completion_scale 4 would."""
    net = _block_net()
    rgb = np.ascontiguousarray(np.resize(small_frame.rgb, (*hw, 3)))
    depth = np.ascontiguousarray(np.resize(small_frame.depth_raw, hw))
    rep = Repairer(net)
    assert rep.completion_grid(hw) < 4
    a = rep.complete(rgb, depth).depth
    b = Repairer(net.trunk(), completion_scale=4).complete(rgb, depth).depth
    assert np.array_equal(a, b)
    assert Repairer(net).completion_grid((480, 640)) == 4


def test_block_network_backends_agree_through_the_repairer(small_frame, tmp_path):
    net = _block_net()
    save_weights(net, tmp_path / "completion.safetensors",
                 TrainConfig(task="completion", arch="completion_guided", model=net.config), 0, {})
    rgb, depth = small_frame.rgb[:37, :53].copy(), small_frame.depth_raw[:37, :53].copy()
    depth.flat[0] = 1.5
    outs = [Repairer.from_pretrained(tmp_path, backend=b, completion_reference=None).complete(rgb, depth).depth
            for b in ("torch", "onnxruntime")]
    m = depth > 0
    assert np.array_equal(outs[0][m], depth[m]) and (outs[0] > 0).all()
    assert np.abs(outs[0] - outs[1]).max() < 1e-4


def test_block_network_needs_completion_scale_1_and_full_resolution_training():
    with pytest.raises(RgbdError, match="completion_scale 1"):
        Repairer(_block_net(), completion_scale=4)
    with pytest.raises(RgbdError, match="step 4 samples its own grid"):
        TrainConfig(task="completion", arch="completion_guided", model={"step": 4}, grids={4: 1.0}).resolved()
    with pytest.raises(RgbdError, match="multiple of 4"):
        TrainConfig(task="completion", arch="completion_guided", model={"step": 4}, crop=190).resolved()


@pytest.fixture()
def guided_completion_weights(tmp_path):
    net = _random(widths=(4, 8, 8, 8, 8), mid_blocks=1)
    save_weights(net, tmp_path / "completion.safetensors",
                 TrainConfig(task="completion", arch="completion_guided", model=net.config), 0, {})
    return tmp_path


@pytest.mark.parametrize("completion_scale", [1, 2])
@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (37, 53), (72, 96)])
def test_repairer_keeps_measured_pixels_and_backends_agree(guided_completion_weights, small_frame, hw,
                                                           completion_scale):
    rgb, depth = small_frame.rgb[: hw[0], : hw[1]].copy(), small_frame.depth_raw[: hw[0], : hw[1]].copy()
    depth.flat[0] = 1.5
    outs = []
    for backend in ("torch", "onnxruntime"):
        rep = Repairer.from_pretrained(guided_completion_weights, backend=backend, completion_scale=completion_scale,
                                       completion_reference=None)  # the coarse grid even on these small frames
        out = rep.complete(rgb, depth)
        m = depth > 0
        assert out.depth.shape == depth.shape and np.isfinite(out.depth).all() and (out.depth > 0).all()
        assert np.array_equal(out.depth[m], depth[m]) and np.array_equal(out.filled, ~m)
        outs.append(out.depth)
    assert np.abs(outs[0] - outs[1]).max() < 1e-4


def test_colour_changes_the_fill(guided_completion_weights, small_frame):
    rep = Repairer.from_pretrained(guided_completion_weights)
    a = rep.complete(small_frame.rgb, small_frame.depth_raw).depth
    b = rep.complete(np.ascontiguousarray(small_frame.rgb[::-1]), small_frame.depth_raw).depth
    holes = small_frame.depth_raw == 0
    assert np.abs(a - b)[holes].max() > 1e-4 and np.array_equal(a[~holes], b[~holes])


@pytest.mark.parametrize("augment", [False, True])
def test_training_pairs_are_deterministic_and_score_only_measured_hidden_pixels(tiny_dataset, augment):
    train, val = completion_frames(tiny_dataset)
    assert set(train) == {"nyuv2", "7scenes_redkitchen"}
    assert not {f.key for fs in train.values() for f in fs} & {f.key for f in val}
    stores = {s: FrameStore(fs) for s, fs in train.items()}
    donors = [d <= 0 for st in stores.values() for d in st.depth if (d <= 0).any()]
    pairs = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, crop=48, grids={1: 0.5, 2: 0.25, 4: 0.25},
                                  seed=2, augment=augment)
    # 72-pixel frames: every 2nd pixel holds a 32-pixel crop, every 4th a 16-pixel one
    assert [pairs.crop_at(s) for s in (1, 2, 4)] == [48, 32, 16]
    grids = [pairs.grid(step) for step in range(40)]
    assert grids == [pairs.grid(step) for step in range(40)] and set(grids) == {1, 2, 4}
    for n in range(12):
        s = (1, 2, 4)[n % 3]
        a, b = pairs.sample(n, s), pairs.sample(n, s)
        assert all(torch.equal(a[k], b[k]) for k in a)
        c = pairs.crop_at(s)
        assert a["depth"].shape == a["target"].shape == (1, c, c) and a["rgb"].shape == (3, c, c)
        assert torch.equal(a["mask"], (a["depth"] > 0).float())
        assert torch.equal(a["depth"][a["mask"] > 0], a["target"][a["mask"] > 0])  # measured = reference
        assert torch.equal(a["base"], torch.from_numpy(initial_fill(a["depth"][0].numpy(), "nearest"))[None])
        scored = a["scored"] > 0
        assert (a["target"][scored] > 0).all() and (a["mask"][scored] == 0).all()
        assert a["rgb"].min() >= 0 and a["rgb"].max() <= 255


def test_validation_on_a_coarse_grid_scores_the_network_as_the_repairer_runs_it(tiny_dataset):
    train, val = completion_frames(tiny_dataset)
    stores = {s: FrameStore(fs) for s, fs in train.items()}
    donors = [d <= 0 for st in stores.values() for d in st.depth if (d <= 0).any()]
    torch.manual_seed(0)
    net = GuidedCompletion(widths=(8, 16, 16, 16, 16), mid_blocks=1)
    full, coarse = (CompletionValidator(val, donors, completion_scale=s) for s in (1, 4))
    a, b = full(net, "cpu"), coarse(net, "cpu")
    assert net.training and a[CompletionValidator.key] != b[CompletionValidator.key]
    # the validator's Repairer runs a copy: the training network keeps its own weight layout
    assert all(p.is_contiguous() for p in net.parameters())
    rep = Repairer(net, completion_scale=4, completion_reference=None)
    manual = coarse.score(lambda d, m, rgb, base: rep.complete(
        rgb[0].permute(1, 2, 0).numpy().astype(np.uint8), d[0, 0].numpy()).depth)
    assert manual == b
    with pytest.raises(RgbdError, match="val_completion_scale is for completion_guided"):
        TrainConfig(task="sr", arch="sr_guided", val_completion_scale=4).resolved()
    with pytest.raises(RgbdError, match="must be 1, 2, 4 or 8"):
        TrainConfig(task="completion", arch="completion_guided", val_completion_scale=3).resolved()


def test_augmented_pairs_differ_only_in_what_augmentation_touches(tiny_dataset):
    train, _ = completion_frames(tiny_dataset)
    stores = {s: FrameStore(fs) for s, fs in train.items()}
    donors = [d <= 0 for st in stores.values() for d in st.depth if (d <= 0).any()]
    plain, aug = (GuidedCompletionPairs(stores, HoleGenerator(donors), donors, crop=48, seed=2, augment=a)
                  for a in (False, True))
    changed_colour = banded = 0
    for n in range(24):
        a, b = plain.sample(n), aug.sample(n)
        assert torch.equal(a["target"], b["target"])  # the same frame and crop: augmentation draws after them
        assert ((b["scored"] >= a["scored"]) | (a["target"] <= 0)).all()  # hides more, never less
        changed_colour += not torch.equal(a["rgb"], b["rgb"])
        banded += bool((b["scored"] > a["scored"]).any())
    assert changed_colour == 24 and 0 < banded < 24


def test_border_band_holes_lie_along_the_edges():
    for seed in range(20):
        m = border_band_holes((40, 60), np.random.default_rng(seed), max_width=8)
        assert m.any() and m.dtype == bool
        assert not m[8:-8, 8:-8].any()  # nothing farther than the widest band from every edge
        rows, cols = m.all(1), m.all(0)  # each band spans a whole row or column
        assert (m == (rows[:, None] | cols[None, :])).all()


def test_photometric_jitter_keeps_range_and_structure():
    rgb = np.zeros((32, 32, 3), np.uint8)
    rgb[:, 16:] = (200, 120, 40)
    for seed in range(10):
        out = photometric_jitter(rgb, np.random.default_rng(seed))
        assert out.shape == rgb.shape and out.dtype == np.float32 and 0 <= out.min() and out.max() <= 255
        assert out[:, 20:].mean() > out[:, :12].mean() + 50  # the edge survives
    assert np.array_equal(photometric_jitter(rgb, np.random.default_rng(3)), photometric_jitter(rgb, np.random.default_rng(3)))


def test_completion_holes_hide_only_measured_pixels():
    ref = np.full((64, 80), 2.0, np.float32)
    ref[10:20, 10:30] = 0
    hidden = completion_holes(ref, np.random.default_rng(0), [])
    assert hidden.any() and not (hidden & (ref == 0)).any()
    dense = np.full((64, 80), 2.0, np.float32)
    donor = np.zeros((32, 40), bool)
    donor[5:15, 5:15] = True
    assert completion_holes(dense, np.random.default_rng(0), [donor]).any()


def test_validation_frames_of_the_shared_data():
    data = shared_data_or_skip()
    train, val = completion_frames(data)
    assert len(val) >= 100 and len({f.source for f in val}) >= 3
    assert all(f.split == "train" for fs in train.values() for f in fs + val)
    assert not {f.key for fs in train.values() for f in fs} & {f.key for f in val}


def test_upside_down_samples_and_their_validation_beside_the_key(tiny_dataset):
    train, val = completion_frames(tiny_dataset)
    stores = {s: FrameStore(fs) for s, fs in train.items()}
    donors = [d <= 0 for st in stores.values() for d in st.depth if (d <= 0).any()]
    make = lambda p: GuidedCompletionPairs(stores, HoleGenerator(donors), donors, crop=48, seed=2,  # noqa: E731
                                           upside_down=p)
    plain, always, half = make(0.0), make(1.0), make(0.5)
    turned = 0
    for n in range(12):
        a, b, c = plain.sample(n), always.sample(n), half.sample(n)
        assert all(torch.equal(a[k].flip(1), b[k]) for k in ("depth", "target", "scored", "rgb", "mask"))
        flipped = not torch.equal(a["target"], c["target"])
        assert all(torch.equal(c[k], (b if flipped else a)[k]) for k in a)   # its own stream
        turned += flipped
    assert 2 <= turned <= 10
    torch.manual_seed(0)
    net = GuidedCompletion(widths=(8, 16, 16, 16, 16), mid_blocks=1)
    upright, both = CompletionValidator(val, donors), CompletionValidator(val, donors, upside_down=True)
    a, b = upright(net, "cpu"), both(net, "cpu")
    assert a[CompletionValidator.key] == b[CompletionValidator.key]          # the key is the upright frames'
    assert a["border_ratio_to_telea"] == b["border_ratio_to_telea"]
    assert "upside_down_ratio_to_telea" in b and "upside_down_ratio_to_telea" not in a
    # the turned cases are the upright ones turned: the same reference and holes (Telea's march is not
    # symmetric, so its RMSE moves a little)
    up = [i for i in both.items if i[0].endswith("@upside_down")]
    flat = [i for i in both.items if not i[0].endswith("@upside_down")]
    assert len(up) == len(flat) == len(val)
    assert np.array_equal(up[0][5], flat[0][5][::-1]) and np.array_equal(up[0][6], flat[0][6][::-1])
    assert abs(up[0][7] - flat[0][7]) < 0.05 * flat[0][7]
    with pytest.raises(RgbdError, match="upside_down is a probability"):
        TrainConfig(task="completion", arch="completion_guided", upside_down=2.0).resolved()


def test_zoom_frame_magnifies_without_making_depth_up():
    h, w = 60, 80
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    rgb = np.dstack([xx * 3, yy * 4, xx + yy]).astype(np.uint8)
    plane = (1.0 + 0.004 * xx + 0.002 * yy).astype(np.float32)
    same_rgb, same = zoom_frame(rgb, plane, 1.0)
    assert np.array_equal(same_rgb, rgb) and np.allclose(same, plane)
    # a slanted plane magnified 2x about its centre: bilinear is exact on a plane, so the zoomed
    # depth is the plane seen through the 40x30 window, to float precision (half-pixel centres)
    _, z = zoom_frame(rgb, plane, 2.0)
    y0, x0 = (h - 30) / 2, (w - 40) / 2
    sy, sx = (yy + 0.5) / 2 - 0.5 + y0, (xx + 0.5) / 2 - 0.5 + x0
    inner = (slice(2, -2), slice(2, -2))
    assert np.allclose(z[inner], (1.0 + 0.004 * sx + 0.002 * sy)[inner], atol=1e-5)
    # a step of 1 m and a hole: magnified, no depth between the two sides, holes stay holes
    step = np.where(xx < 40, 1.0, 2.0).astype(np.float32)
    step[20:30, 10:20] = 0
    zr, zs = zoom_frame(rgb, step, 2.5, 0.2, 0.1)
    assert zr.shape == rgb.shape and zs.shape == step.shape and zs.dtype == np.float32
    assert np.isin(zs, [0.0, 1.0, 2.0]).all()
    assert (zs == 0).any() and (zs == 1).any()


def test_zoomed_samples_and_their_validation_beside_the_key(tiny_dataset):
    train, val = completion_frames(tiny_dataset)
    stores = {s: FrameStore(fs) for s, fs in train.items()}
    donors = [d <= 0 for st in stores.values() for d in st.depth if (d <= 0).any()]
    make = lambda p: GuidedCompletionPairs(stores, HoleGenerator(donors), donors, crop=48, seed=2, zoom=p)  # noqa: E731
    plain, half = make(0.0), make(0.5)
    zoomed = 0
    for n in range(12):
        a, c = plain.sample(n), half.sample(n)
        same = all(torch.equal(a[k], c[k]) for k in a)
        zoomed += not same
        assert c["target"].shape == a["target"].shape
    assert 2 <= zoomed <= 10   # the rest are the plain sampler's samples: zoom draws from its own stream
    torch.manual_seed(0)
    net = GuidedCompletion(widths=(8, 16, 16, 16, 16), mid_blocks=1)
    flat, both = CompletionValidator(val, donors), CompletionValidator(val, donors, zoom=2.0)
    a, b = flat(net, "cpu"), both(net, "cpu")
    assert a[CompletionValidator.key] == b[CompletionValidator.key]          # the key is the frames as taken
    assert a["border_ratio_to_telea"] == b["border_ratio_to_telea"]
    assert "zoom_ratio_to_telea" in b and "zoom_ratio_to_telea" not in a
    z = [i for i in both.items if i[0].endswith("@zoom")]
    assert len(z) == len(val)
    rgb, ref = val[0].load()
    assert np.array_equal(z[0][5], zoom_frame(rgb, ref, 2.0)[1])
    with pytest.raises(RgbdError, match="zoom is a probability"):
        TrainConfig(task="completion", arch="completion_guided", zoom=1.5).resolved()
    with pytest.raises(RgbdError, match="val_zoom is a magnification"):
        TrainConfig(task="completion", arch="completion_guided", val_zoom=0.5).resolved()
    with pytest.raises(RgbdError, match="the error head's and the mixer's validators have neither"):
        TrainConfig(task="error", arch="error_head", completion="c.safetensors", val_zoom=2.0).resolved()
