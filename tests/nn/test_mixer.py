"""The fill mixer: a per-pixel softmax over candidate fills against the formula, its start at
the network's fill, relative units, gradients, odd sizes; the classical candidates against the
fills they are made of."""

import numpy as np
import torch

from rgbd_repair.classical.candidates import MIX_CANDIDATES, classical_candidates, grid_distance, grid_upsample
from rgbd_repair.classical.fills import inpaint_telea
from rgbd_repair.classical.propagation import colour_propagation
from rgbd_repair.data.synthetic import demo_frame
from rgbd_repair.nn.mixer import FillMixer, grid_upsample_torch


def _inputs(h, w, b=2, seed=0, step=4):
    g = torch.Generator().manual_seed(seed)
    gh, gw = -(-h // step), -(-w // step)
    mask = (torch.rand(b, 1, gh, gw, generator=g) > 0.4).float()
    fill = 1 + torch.rand(b, 1, h, w, generator=g)
    classical = 1 + torch.rand(b, 2, gh, gw, generator=g)
    dist = torch.rand(b, 1, gh, gw, generator=g) * 30
    return torch.rand(b, 3, gh, gw, generator=g) * 255, mask, fill, classical, dist


def test_mix_is_the_softmax_mix_of_the_candidates_at_full_resolution():
    torch.manual_seed(0)
    mixer = FillMixer()
    for p in mixer.parameters():  # away from the start, so that every candidate has a share
        p.data += 0.05 * torch.randn_like(p)
    for h, w in ((37, 53), (64, 64), (9, 130)):
        x = _inputs(h, w)
        out = mixer(*x)
        assert out.shape == (2, 3, h, w) and (out[:, 1:] >= 0).all()
        weights, errors, _ = mixer.grid_outputs(*x)
        assert weights.shape == (2, 3, -(-h // 4), -(-w // 4)) and torch.allclose(weights.sum(1), torch.ones(1))
        # the reference: weights, errors and classical fills bilinear on the grid positions, then the mix
        up = lambda t: np.stack([[grid_upsample(c, 4, (h, w)) for c in b] for b in t.detach().numpy()])  # noqa: E731
        wu, cu = up(weights), up(x[3])
        ref = wu[:, 0] * x[2][:, 0].numpy() + (wu[:, 1:] * cu).sum(1)
        np.testing.assert_allclose(out[:, 0].detach().numpy(), ref, rtol=1e-5)
        np.testing.assert_allclose(out[:, 1:].detach().numpy(), up(errors), rtol=1e-5, atol=1e-7)
        cands = np.concatenate([x[2].numpy(), cu], 1)  # a convex mix stays within the candidates
        assert (out[:, 0].detach().numpy() >= cands.min(1) - 1e-5).all()
        assert (out[:, 0].detach().numpy() <= cands.max(1) + 1e-5).all()


def test_untrained_mixer_starts_at_the_network_fill():
    torch.manual_seed(0)
    mixer = FillMixer()
    x = _inputs(48, 64)
    weights, _, _ = mixer.grid_outputs(*x)
    torch.testing.assert_close(weights[:, 0], torch.full_like(weights[:, 0], 1 / (1 + 2 * np.exp(-3.0))))
    assert len(MIX_CANDIDATES) == mixer.k == 3


def test_error_outputs_are_in_relative_units_and_gradients_reach_every_layer():
    torch.manual_seed(0)
    mixer = FillMixer()
    mixer.out.weight.data.normal_(0, 0.05)  # away from its zero start, so that gradients pass it
    rgb, mask, fill, classical, dist = _inputs(40, 56, b=1)
    a = mixer(rgb, mask, fill, classical, dist)
    b = mixer(rgb, mask, 3 * fill, 3 * classical, dist)  # the same frame 3x farther: 3x the mix and its error
    assert torch.allclose(3 * a, b, rtol=1e-4, atol=1e-6)
    (a[:, 0].sum() + a[:, 1:].sum()).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
               for p in mixer.parameters())


def test_grid_upsample_reads_each_pixel_at_its_grid_position():
    """Bilinear on the corner grid, the last sample held past it; NumPy and PyTorch alike."""
    rng = np.random.default_rng(0)
    for step, (h, w) in ((4, (37, 53)), (2, (9, 130)), (1, (5, 7))):
        a = rng.random((-(-h // step), -(-w // step))).astype(np.float32)
        gy, gx = np.minimum(np.arange(h) / step, a.shape[0] - 1), np.minimum(np.arange(w) / step, a.shape[1] - 1)
        y0, x0 = np.floor(gy).astype(int), np.floor(gx).astype(int)
        y1, x1 = np.minimum(y0 + 1, a.shape[0] - 1), np.minimum(x0 + 1, a.shape[1] - 1)
        fy, fx = (gy - y0)[:, None], (gx - x0)[None]
        ref = (a[y0][:, x0] * (1 - fy) * (1 - fx) + a[y0][:, x1] * (1 - fy) * fx
               + a[y1][:, x0] * fy * (1 - fx) + a[y1][:, x1] * fy * fx)
        np.testing.assert_allclose(grid_upsample(a, step, (h, w)), ref, atol=1e-6)
        t = grid_upsample_torch(torch.from_numpy(a)[None, None], step, (h, w))[0, 0].numpy()
        np.testing.assert_allclose(t, ref, atol=1e-6)


def test_classical_candidates_are_the_fills_on_their_grid():
    f = demo_frame(96, 72)
    rgb, depth = f.rgb, f.depth_raw
    for step in (1, 4):
        fills = classical_candidates(depth, rgb, step)
        grid, colour = depth[::step, ::step], rgb[::step, ::step]
        assert fills.shape == (2, *grid.shape) and fills.dtype == np.float32
        np.testing.assert_array_equal(fills[0], inpaint_telea(colour, grid, 2))
        np.testing.assert_allclose(fills[1], colour_propagation(colour, grid, level=1, sweeps=0), rtol=1e-6)
        assert all(np.array_equal(c[grid > 0], grid[grid > 0]) for c in fills)  # measured grid pixels kept
    empty = np.zeros_like(depth)
    empty[1, 1] = 2.0  # no measured pixel on the grid: the frame's mean measured depth
    assert np.array_equal(classical_candidates(empty, rgb, 4), np.full((2, 18, 24), 2.0, np.float32))
    dist = grid_distance(depth, 4)
    grid = depth[::4, ::4]
    assert dist.shape == grid.shape and (dist[grid > 0] == 0).all() and (dist[grid == 0] >= 4).all()
