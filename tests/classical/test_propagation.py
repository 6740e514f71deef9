"""The colour-affinity propagation (baselines.colour_propagation): against a dense solve written
from the formula, its coarse-to-fine form, measured depth kept, odd sizes, and the completion
network that reads it beside the nearest fill (GuidedCompletion(fill="nearest+propagation"))."""

import numpy as np
import pytest
import torch

from rgbd_repair import Repairer
from rgbd_repair.classical.fills import COMPLETION_BASELINES, initial_fill, nearest_fill
from rgbd_repair.classical.propagation import colour_propagation
from rgbd_repair.data.holes import HoleGenerator
from rgbd_repair.data.pairs import GuidedCompletionPairs
from rgbd_repair.data.sources import FrameStore, completion_donors, completion_frames
from rgbd_repair.nn.completion import GuidedCompletion
from rgbd_repair.training.config import TrainConfig, init_from
from rgbd_repair.training.loop import save_weights


def _reference(rgb, depth):
    """The propagation written pixel by pixel: each missing pixel the weighted mean of its 8
    neighbours, w = exp(-(g_i - g_j)^2 / s_i), s_i = max(0.6 var(window), 2e-6, min_j (g_i -
    g_j)^2 / ln 100), weights summing to 1, measured pixels held; one dense solve."""
    gray = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0
    h, w = depth.shape
    n = h * w
    A, b = np.eye(n), np.zeros(n)
    for y in range(h):
        for x in range(w):
            i = y * w + x
            if depth[y, x] > 0:
                b[i] = depth[y, x]
                continue
            nbs = [(y + dy, x + dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                   if (dy, dx) != (0, 0) and 0 <= y + dy < h and 0 <= x + dx < w]
            window = np.array([gray[y, x]] + [gray[p] for p in nbs])
            d2 = np.array([(gray[p] - gray[y, x]) ** 2 for p in nbs])
            s = max(0.6 * window.var(), 2e-6, d2.min() / np.log(100.0))
            wt = np.exp(-np.minimum(d2 / s, 30.0))
            wt /= wt.sum()
            for (py, px), v in zip(nbs, wt):
                A[i, py * w + px] -= v
    return np.linalg.solve(A, b).reshape(h, w)


def _scene(h, w, seed=0):
    """Two surfaces of different colour (1 m left, 3 m right of a slanted edge), a hole across the
    edge, and colour noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    right = xx > w / 2 + (yy - h / 2) * 0.3
    rgb = np.where(right[..., None], [200, 60, 40], [30, 90, 180]).astype(np.float64)
    rgb = np.clip(rgb + rng.normal(0, 4, rgb.shape), 0, 255).astype(np.uint8)
    truth = np.where(right, 3.0, 1.0).astype(np.float32)
    depth = truth.copy()
    depth[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4] = 0
    return rgb, depth, truth


@pytest.mark.parametrize("hw", [(9, 13), (16, 11)])
def test_exact_solve_matches_the_formula(hw):
    rgb, depth, _ = _scene(*hw, seed=hw[0])
    depth[0, :3] = 0  # holes against the frame's edge too
    out = colour_propagation(rgb, depth, level=0)
    ref = _reference(rgb, depth)
    assert np.abs(out - ref).max() < 1e-4
    m = depth > 0
    assert np.array_equal(out[m], depth[m])


@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (37, 53), (72, 96)])
@pytest.mark.parametrize("level,sweeps", [(0, 0), (2, 0), (2, 10), (3, 4)])
def test_measured_depth_kept_at_any_size(hw, level, sweeps):
    rgb, depth, _ = _scene(*hw)
    depth.flat[0] = 1.5
    out = colour_propagation(rgb, depth, level=level, sweeps=sweeps)
    m = depth > 0
    assert out.shape == depth.shape and out.dtype == np.float32 and np.isfinite(out).all()
    assert np.array_equal(out[m], depth[m]) and (out > 0).all()


def test_fill_follows_the_colour_across_a_depth_edge():
    rgb, depth, truth = _scene(72, 96)
    hidden = depth == 0
    err = {name: float(np.sqrt(np.mean((fn(rgb, depth) - truth)[hidden] ** 2)))
           for name, fn in (("nearest", nearest_fill), ("exact", lambda r, d: colour_propagation(r, d, level=0)),
                            ("coarse", colour_propagation), ("telea", COMPLETION_BASELINES["opencv_telea"]))}
    assert err["exact"] < 0.15 and err["coarse"] < 0.2  # (0.10 and 0.12 m; nearest 0.48, Telea 0.36)
    assert err["coarse"] < 0.5 * min(err["nearest"], err["telea"])


def test_nothing_or_everything_measured_returns_the_input():
    rgb = np.zeros((8, 8, 3), np.uint8)
    for d in (np.zeros((8, 8), np.float32), np.full((8, 8), 2.0, np.float32)):
        assert np.array_equal(colour_propagation(rgb, d), d)


def test_worst_case_inputs_stay_finite():
    """A constant colour (every weight equal), a random colour (weights down to the floor) and a
    single measured pixel."""
    rng = np.random.default_rng(1)
    for rgb in (np.full((40, 50, 3), 128, np.uint8), rng.integers(0, 256, (40, 50, 3)).astype(np.uint8)):
        d = np.zeros((40, 50), np.float32)
        d[20, 25] = 2.0
        for level in (0, 2):
            out = colour_propagation(rgb, d, level=level)
            assert np.allclose(out, 2.0, atol=1e-4)


@pytest.mark.parametrize("fill, level", [("nearest+propagation", 2), ("nearest+fine_propagation", 1)])
def test_the_network_fill_is_nearest_then_the_propagation_of_its_grid(fill, level):
    rgb, depth, _ = _scene(72, 96)
    with pytest.raises(ValueError, match="colour"):
        initial_fill(depth, fill)
    both = initial_fill(depth, fill, rgb)
    assert both.shape == (72, 96, 2) and both.dtype == np.float32
    assert np.array_equal(both[..., 0], initial_fill(depth, "nearest"))
    assert np.array_equal(both[..., 1], colour_propagation(rgb, depth, level=level, sweeps=0))


def test_the_fine_guide_is_closer_to_the_exact_solution():
    """Solved one level finer, the guide is nearer the exact (level 0) propagation."""
    rgb, depth, _ = _scene(96, 128)
    exact = colour_propagation(rgb, depth, level=0)
    hole = depth <= 0
    err = {f: np.abs(initial_fill(depth, f, rgb)[..., 1] - exact)[hole].mean()
           for f in ("nearest+propagation", "nearest+fine_propagation")}
    assert err["nearest+fine_propagation"] < err["nearest+propagation"]


def _save(net, path):
    save_weights(net, path, TrainConfig(task="completion", arch="completion_guided", model=net.config), 0, {})


@pytest.mark.parametrize("step", [1, 2])
def test_propagation_channel_starts_silent_and_the_repairer_passes_it(tmp_path, step):
    """A network started from a nearest-fill file computes what that file's network computes
    (the new channel's weights at zero) through the Repairer, ONNX Runtime included; once the
    channel has weight, the propagation changes the fill."""
    torch.manual_seed(0)
    near = GuidedCompletion(widths=(4, 8, 8, 8, 8), mid_blocks=1, step=step)
    with torch.no_grad():
        for p in near.parameters():
            p.normal_(0, 0.05)
    (tmp_path / "near").mkdir()
    _save(near, tmp_path / "near" / "completion.safetensors")
    net = GuidedCompletion(widths=(4, 8, 8, 8, 8), mid_blocks=1, step=step, fill="nearest+propagation")
    assert net.config["fill"] == "nearest+propagation" and "fill" not in near.config and net.inp.in_channels == 8
    assert init_from(net, "completion_guided", tmp_path / "near" / "completion.safetensors") == ["inp.weight"]
    assert torch.count_nonzero(net.inp.weight[:, 7:]) == 0
    (tmp_path / "prop").mkdir()
    _save(net, tmp_path / "prop" / "completion.safetensors")
    rgb, depth, _ = _scene(72, 96)
    a = Repairer.from_pretrained(tmp_path / "near", completion_reference=None).complete(rgb, depth).depth
    rep = Repairer.from_pretrained(tmp_path / "prop", completion_reference=None)
    assert rep.modules["completion"].fill == "nearest+propagation"
    assert np.allclose(rep.complete(rgb, depth).depth, a, atol=1e-5)
    ort = Repairer.from_pretrained(tmp_path / "prop", backend="onnxruntime", completion_reference=None)
    assert np.allclose(ort.complete(rgb, depth).depth, a, atol=1e-3)
    with torch.no_grad():
        net.inp.weight[:, 7:].normal_(0, 0.5)
    _save(net, tmp_path / "prop" / "completion.safetensors")
    b = Repairer.from_pretrained(tmp_path / "prop", completion_reference=None).complete(rgb, depth).depth
    assert np.abs(b - a)[depth <= 0].max() > 1e-3 and np.array_equal(b[depth > 0], a[depth > 0])
    with pytest.raises(ValueError, match="nearest\\+fine_propagation"):
        GuidedCompletion(fill="propagation")


def test_training_pairs_carry_the_propagation_channel(tiny_dataset):
    train, _ = completion_frames(tiny_dataset)
    stores = {s: FrameStore(fs) for s, fs in train.items()}
    donors = completion_donors(stores)
    pairs = {fill: GuidedCompletionPairs(stores, HoleGenerator(donors), donors, 48, seed=2, fill=fill, fill_step=2)
             for fill in ("nearest", "nearest+propagation", "nearest+fine_propagation")}
    for n, fill in zip(range(4), ("nearest+propagation", "nearest+fine_propagation") * 2):
        a, b = pairs["nearest"].sample(n), pairs[fill].sample(n)
        for k in ("depth", "mask", "rgb", "target", "scored"):
            assert torch.equal(a[k], b[k])
        assert b["base"].shape == (2, 24, 24) and torch.equal(b["base"][:1], a["base"])
        rgb = b["rgb"].permute(1, 2, 0).numpy()
        want = initial_fill(b["depth"][0].numpy()[::2, ::2], fill, rgb[::2, ::2])
        assert np.array_equal(b["base"].permute(1, 2, 0).numpy(), want)


def test_holes_smaller_than_a_coarse_cell():
    """Every coarse cell holds a measured pixel: nothing is left to solve there, and the holes
    take the interpolated coarse depth (a smooth ramp: close to it)."""
    rgb, _, _ = _scene(64, 80)
    yy, xx = np.mgrid[:64, :80]
    ramp = (1.0 + 0.01 * xx + 0.005 * yy).astype(np.float32)
    depth = np.where((yy % 4 == 1) & (xx % 4 == 2), 0, ramp).astype(np.float32)
    for level, sweeps in ((2, 0), (2, 10), (1, 3)):
        out = colour_propagation(rgb, depth, level=level, sweeps=sweeps)
        assert np.array_equal(out[depth > 0], depth[depth > 0])
        assert np.abs(out - ramp)[depth <= 0].max() < 0.03
