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
    mask = (torch.rand(b, 1, h, w, generator=g) > 0.4).float()
    cands = 1 + torch.rand(b, 3, h, w, generator=g)
    dist = torch.rand(b, 1, -(-h // step), -(-w // step), generator=g) * 30
    return torch.rand(b, 3, h, w, generator=g) * 255, mask, cands, dist


def test_mix_is_the_softmax_of_the_logits_over_the_candidates():
    torch.manual_seed(0)
    mixer = FillMixer()
    for p in mixer.parameters():  # away from the start, so that every candidate has a share
        p.data += 0.05 * torch.randn_like(p)
    for h, w in ((37, 53), (64, 64), (9, 130)):
        rgb, mask, cands, dist = _inputs(h, w)
        out = mixer(rgb, mask, cands, dist)
        assert out.shape == (2, 3, h, w) and (out[:, 1:] >= 0).all()
        logits, _, _ = mixer.logits(rgb, mask, cands, dist)
        e = np.exp(logits.detach().double().numpy())
        ref = (e / e.sum(1, keepdims=True) * cands.double().numpy()).sum(1)
        ref = np.where(mask[:, 0].numpy() > 0, cands[:, 0].numpy(), ref)
        np.testing.assert_allclose(out[:, 0].detach().numpy(), ref, rtol=1e-5)
        lo, hi = cands.min(1).values, cands.max(1).values  # a convex mix stays within the candidates
        assert (out[:, 0] >= lo - 1e-5).all() and (out[:, 0] <= hi + 1e-5).all()
        assert torch.equal(out[:, 0][mask[:, 0] > 0], cands[:, 0][mask[:, 0] > 0])  # measured: as given


def test_untrained_mixer_starts_at_the_network_fill():
    torch.manual_seed(0)
    mixer = FillMixer()
    rgb, mask, cands, dist = _inputs(48, 64)
    logits, _, _ = mixer.logits(rgb, mask, cands, dist)
    share = torch.softmax(logits, 1)[:, 0]
    torch.testing.assert_close(share, torch.full_like(share, 1 / (1 + 2 * np.exp(-6.0))))  # the same everywhere
    assert len(MIX_CANDIDATES) == mixer.k == 3


def test_error_outputs_are_in_relative_units_and_gradients_reach_every_layer():
    torch.manual_seed(0)
    mixer = FillMixer()
    mixer.out.weight.data.normal_(0, 0.05)  # away from its zero start, so that gradients pass it
    rgb, mask, cands, dist = _inputs(40, 56, b=1)
    a = mixer(rgb, mask, cands, dist)
    b = mixer(rgb, mask, 3 * cands, dist)  # the same frame 3x farther: 3x the mix and its error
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
    fills = classical_candidates(depth, rgb, 1)
    assert fills.shape == (2, 72, 96) and fills.dtype == np.float32
    np.testing.assert_array_equal(fills[0], inpaint_telea(rgb, depth, 2))
    np.testing.assert_allclose(fills[1], colour_propagation(rgb, depth, level=1, sweeps=0), rtol=1e-6)
    coarse = classical_candidates(depth, rgb, 4)
    m = depth > 0
    assert all(np.array_equal(c[m], depth[m]) for c in coarse)  # measured pixels kept at full resolution
    grid = depth[::4, ::4]
    telea = inpaint_telea(rgb[::4, ::4], grid, 2)
    np.testing.assert_allclose(coarse[0][~m], grid_upsample(telea, 4, depth.shape)[~m], rtol=1e-6)
    empty = np.zeros_like(depth)
    empty[1, 1] = 2.0  # no measured pixel on the grid: solved at full resolution
    assert np.allclose(classical_candidates(empty, rgb, 4), 2.0, atol=0.05)  # Telea: millimetres and its gradient
    dist = grid_distance(depth, 4)
    assert dist.shape == grid.shape and (dist[grid > 0] == 0).all() and (dist[grid == 0] >= 4).all()
