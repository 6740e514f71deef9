"""Every network can learn: each overfits one fixed small batch (its loss falls at least 10x
within a few hundred Adam steps), the check to pass before any long training run. The loss and
learning rate are the ones named in each test; docs/METHOD.md says what failed before."""

import numpy as np
import pytest
import torch

from rgbd_repair.classical.fills import initial_fill
from rgbd_repair.classical.upsampling import sr_base
from rgbd_repair.core.sampling import downsample
from rgbd_repair.data.synthetic import demo_frame
from rgbd_repair.nn.common import to_rgbd
from rgbd_repair.nn.completion import CompletionNet
from rgbd_repair.nn.super_resolution import FastGuidedSR, GuidedSR, SuperResolutionNet, guided_inputs
from rgbd_repair.training.losses import completion_loss, masked_loss, sr_loss

pytestmark = pytest.mark.slow


def _fall(model, loss_fn, steps: int, lr: float = 2e-3) -> float:
    """Loss at the first step divided by the loss at the last."""
    opt = torch.optim.Adam(model.parameters(), lr)
    first = last = None
    for _ in range(steps):
        loss = loss_fn()
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
        last = loss.item()
    return first / last


def _frame(w, h):
    f = demo_frame(w, h, seed=3)
    rgb = torch.from_numpy(f.rgb.astype(np.float32)).permute(2, 0, 1)[None]
    return f, rgb, torch.from_numpy(f.depth_true)[None, None]


def test_completion_net_overfits_one_batch():
    f, _, ref = _frame(64, 48)
    mask = torch.from_numpy(f.depth_raw > 0).float()[None, None]
    base = torch.from_numpy(initial_fill(f.depth_raw.copy()))[None, None]
    torch.manual_seed(0)
    net = CompletionNet()
    # the SPEC's loss (squared error, hidden pixels weighted 6); with L1 the same batch fell only 2.2x
    assert _fall(net, lambda: completion_loss(net(ref * mask, mask, base), ref, mask, 1.0, 6.0, "l2"), 250) > 10


def _sr_batch():
    f, rgb, ref = _frame(48, 32)
    s = 4
    lr_rgb, lr_d = downsample(f.rgb, s), downsample(f.depth_true, s)
    x = to_rgbd(torch.from_numpy(lr_rgb.astype(np.float32)).permute(2, 0, 1)[None], torch.from_numpy(lr_d)[None, None])
    b = torch.from_numpy(sr_base(lr_rgb, lr_d, s, f.rgb)).permute(2, 0, 1)[None]
    return x, to_rgbd(b[:, :3], b[:, 3:]), to_rgbd(rgb, ref)


def test_paper_sr_net_overfits_one_batch():
    x, base, target = _sr_batch()
    torch.manual_seed(0)
    net = SuperResolutionNet(4)
    assert _fall(net, lambda: sr_loss(net(x, base), target, 30.0, "l1"), 150) > 10


def test_fast_guided_sr_overfits_one_batch():
    x, base, target = _sr_batch()
    torch.manual_seed(0)
    net = FastGuidedSR(4)
    assert _fall(net, lambda: sr_loss(net(x, base), target, 30.0, "l2"), 100) > 10


def test_guided_sr_overfits_one_batch():
    f, rgb, ref = _frame(64, 48)
    lr = torch.from_numpy(downsample(f.depth_true, 4, "bicubic", depth=True, grid="center"))[None, None]
    x, mu = guided_inputs(rgb, lr, 4, "center")
    torch.manual_seed(0)
    net = GuidedSR()
    assert _fall(net, lambda: (net(x, mu) - ref).abs().mean(), 300) > 10


@pytest.mark.parametrize("base, fine_blocks", [("joint_bilateral", 0), ("joint_bilateral_taps+bicubic", 0),
                                               ("joint_bilateral_taps+bicubic", 2)])
def test_guided_sr_on_joint_bilateral_base_overfits_one_batch(base, fine_blocks):
    """GuidedSR correcting joint bilateral upsampling (``base`` ``joint_bilateral``, or
    re-weighing its taps with the ``pick`` head, with or without full-resolution ``fine``
    blocks) on every-4th-pixel input: it starts at that upsampling and learns from there."""
    from rgbd_repair.core.sampling import joint_bilateral_upsample_torch

    f, rgb, ref = _frame(64, 48)
    lr = torch.from_numpy(np.ascontiguousarray(f.depth_true[::4, ::4]))[None, None]
    x, mu = guided_inputs(rgb, lr, 4, "corner", base=base)
    torch.manual_seed(0)
    net = GuidedSR(base=base, fine_blocks=fine_blocks)
    torch.testing.assert_close(net(x, mu), joint_bilateral_upsample_torch(lr, rgb, 4, "corner"), rtol=1e-5, atol=1e-5)
    assert _fall(net, lambda: (net(x, mu) - ref).abs().mean(), 300) > 10


@pytest.mark.parametrize("norm", ["l1", "rmse"])
def test_guided_completion_overfits_one_batch(norm):
    from rgbd_repair.nn.completion import GuidedCompletion

    f, rgb, ref = _frame(64, 48)
    mask = torch.from_numpy(f.depth_raw > 0).float()[None, None]
    base = torch.from_numpy(initial_fill(f.depth_raw.copy(), "nearest"))[None, None]
    hidden = mask == 0
    torch.manual_seed(0)
    net = GuidedCompletion()
    # the training loss: absolute error (or the RMSE) in metres on the hidden pixels
    assert _fall(net, lambda: masked_loss(net(ref * mask, mask, rgb, base) - ref, hidden.float(), norm), 300) > 10


def test_block_completion_overfits_one_batch():
    """GuidedCompletion with step 4 (the trunk on every 4th pixel, full-resolution blocks in and out)."""
    from rgbd_repair.nn.completion import GuidedCompletion

    f, rgb, ref = _frame(64, 48)
    mask = torch.from_numpy(f.depth_raw > 0).float()[None, None]
    base = torch.from_numpy(initial_fill(f.depth_raw[::4, ::4].copy(), "nearest"))[None, None]
    hidden = mask == 0
    torch.manual_seed(0)
    net = GuidedCompletion(step=4)
    assert _fall(net, lambda: masked_loss(net(ref * mask, mask, rgb, base) - ref, hidden.float(), "rmse"), 300) > 10
