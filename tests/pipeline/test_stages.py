"""The networks behind one call each (rgbd_repair.pipeline.stages): a completion network takes the
full-resolution frame and returns its fill, a super-resolution network the low resolution and
returns the up-sampled depth; the Repairer around them only keeps the measured pixels."""

import numpy as np
import torch

from rgbd_repair import Repairer
from rgbd_repair.core.sampling import downsample
from rgbd_repair.nn.completion import GuidedCompletion
from rgbd_repair.nn.super_resolution import GuidedSR
from rgbd_repair.pipeline.stages import Completion, Fill, SuperResolution, Upsampled


def _step_net(step, seed=0):
    torch.manual_seed(seed)
    net = GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=1, step=step).eval()
    with torch.no_grad():
        for p in (net.out.weight, *((net.stem.weight, net.head.weight) if step > 1 else ())):
            p.normal_(0, 0.05)
    return net


def test_completion_returns_the_fill_the_repairer_keeps_measured_pixels_around(small_frame):
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    for step, shape in ((1, None), (4, None), (4, (144, 192))):  # (4, small frame): the trunk alone
        rep = Repairer(_step_net(step), completion_reference=shape or (72, 96))
        fill = Completion(rep.modules["completion"], rep._runner, 1, rep.completion_reference)(depth, rgb)
        assert isinstance(fill, Fill) and fill.depth.shape == depth.shape and fill.depth.dtype == np.float32
        assert fill.grid == (2 if shape else 1)  # the trunk on every 2nd pixel of a frame half the reference's side
        raw = rep.complete(rgb, depth, keep_measured=False).depth
        kept = rep.complete(rgb, depth).depth
        assert np.array_equal(raw, fill.depth)
        m = depth > 0
        assert np.array_equal(kept[m], depth[m]) and np.array_equal(kept[~m], fill.depth[~m])


def test_super_resolution_returns_the_upsampled_depth_and_its_colour(small_frame):
    torch.manual_seed(0)
    net = GuidedSR(widths=(8, 8, 8), mid_blocks=1).eval()
    with torch.no_grad():
        net.out.weight.normal_(0, 0.05)
    rep = Repairer(sr={4: net})
    rgb = small_frame.rgb
    lr = downsample(small_frame.depth_true.astype(np.float32), 4, "nearest", grid="corner")
    rgb_lr = downsample(rgb, 4, "nearest", grid="corner")
    out = SuperResolution(net, rep._runner("sr_x4"), 4)(rgb_lr, lr, rgb, "corner", 768, 48, 16)
    assert isinstance(out, Upsampled) and out.depth.shape == rgb.shape[:2] and (out.depth >= 0).all()
    assert out.rgb is rgb  # the guide colour is the output colour
    got = rep.upsample(rgb, lr, 4, keep_measured=False, grid="corner")
    assert np.array_equal(got.depth, out.depth)
