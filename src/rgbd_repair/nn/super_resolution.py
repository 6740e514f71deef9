"""The super-resolution networks and the inputs they are built from."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..core.sampling import (
    JBU_TAPS,
    joint_bilateral_taps,
    joint_bilateral_upsample_torch,
    upsample_torch,
)
from .common import _SLOPE, _zero_init
from .ops import DEFAULT_DEPTH_THRESHOLD, DepthAdaptiveConv2d, depth_adaptive_masks


class _DenseBlock(nn.Module):
    def __init__(self, cin: int, growth: int) -> None:
        super().__init__()
        self.conv1 = DepthAdaptiveConv2d(cin, growth, 3)
        self.conv2 = DepthAdaptiveConv2d(growth, growth, 3)

    def forward(self, x: Tensor, masks: Tensor) -> Tensor:
        y = F.leaky_relu(self.conv1(x, masks), _SLOPE)
        y = F.leaky_relu(self.conv2(y, masks), _SLOPE)
        return torch.cat([x, y], 1)


class SuperResolutionNet(nn.Module):
    """Super-resolution of RGB-D by ``scale`` (2, 4 or 8) with depth-adaptive convolutions (SPEC 5).

    ``forward(rgbd) -> rgbd``: (B, 4, h, w) normalised RGB-D (see :func:`to_rgbd`) to
    (B, 4, scale*h, scale*w). The depth-adaptive masks are computed once from the input depth
    and shared by every feature-extraction layer (AConv0, the 5 dense blocks, AConv6).
    Up-sampling: 3x3 convolution to ``max(128, 8 * scale^2)`` channels (128 as in the paper at
    x2 and x4; more at x8 so that 8 channels remain after the shuffle), pixel shuffle, 1x1
    convolution to 4 channels, tanh.

    ``residual=True`` (our default, a deviation from the paper) adds the tanh output to a
    high-resolution estimate ``base`` (B, 4, s*h, s*w) in the same normalised form, so the network
    learns a correction rather than the whole image, and starts (last layer at zero) from that
    estimate. The Repairer and training pass colour interpolated bilinearly and, where the
    full-resolution colour image is known (guided up-sampling), depth from joint bilateral
    upsampling (:func:`rgbd_repair.classical.upsampling.sr_base`); without ``base`` the input is
    interpolated bilinearly on the sampling grid. ``residual=False`` is the paper's form.
    """

    def __init__(self, scale: int = 4, features: int = 64, growth: int = 64, blocks: int = 5,
                 threshold: float = DEFAULT_DEPTH_THRESHOLD, residual: bool = True) -> None:
        super().__init__()
        if scale not in (2, 4, 8):
            raise ValueError(f"scale must be 2, 4 or 8, got {scale}")
        self.scale, self.threshold, self.residual = scale, threshold, residual
        self.config = dict(scale=scale, features=features, growth=growth, blocks=blocks, threshold=threshold,
                           residual=residual)
        self.conv0 = DepthAdaptiveConv2d(4, features, 3)
        self.blocks = nn.ModuleList(_DenseBlock(features + i * growth, growth) for i in range(blocks))
        self.conv6 = DepthAdaptiveConv2d(features + blocks * growth, features, 3)
        up = max(128, 8 * scale * scale)
        self.conv7 = nn.Conv2d(2 * features, up, 3, padding=1)
        self.shuffle = nn.PixelShuffle(scale)
        self.out = nn.Conv2d(up // (scale * scale), 4, 1)
        if residual:  # start exactly at the interpolation
            _zero_init(self.out)

    def forward(self, rgbd: Tensor, base: Tensor | None = None) -> Tensor:
        masks = depth_adaptive_masks(rgbd[:, 3:4], 3, self.threshold)
        x0 = F.leaky_relu(self.conv0(rgbd, masks), _SLOPE)
        x = x0
        for block in self.blocks:
            x = block(x, masks)
        x = F.leaky_relu(self.conv6(x, masks), _SLOPE)
        x = torch.cat([x, x0], 1)
        x = F.leaky_relu(self.shuffle(self.conv7(x)), _SLOPE)
        y = torch.tanh(self.out(x))
        if self.residual:
            y = y + (upsample_torch(rgbd, self.scale, "bilinear") if base is None else base)
        return y


class FastGuidedSR(nn.Module):
    """Lean guided super-resolution by ``scale`` for the ``realtime`` weights (not in the paper).

    ``forward(rgbd, base) -> rgbd`` with the interface of :class:`SuperResolutionNet`:
    ``rgbd`` (B,4,h,w) normalised, ``base`` (B,4,s*h,s*w) normalised (colour: the
    full-resolution image where known; depth: joint bilateral upsampling, see
    :func:`rgbd_repair.classical.upsampling.sr_base`). The network sees the full-resolution colour, the
    joint bilateral depth and the bilinear depth, rearranged onto the low-resolution grid
    (pixel unshuffle, so that every convolution runs on h*w positions) beside the
    low-resolution depth; ``layers`` 3x3 convolutions of ``channels`` channels with LeakyReLU
    predict a depth correction for each of the s*s sub-pixels (pixel shuffle), added to the
    joint bilateral depth. The last layer starts at zero, so the untrained network returns
    ``base``; the colour is returned as ``base``'s.
    """

    def __init__(self, scale: int = 2, channels: int = 32, layers: int = 4) -> None:
        super().__init__()
        if scale not in (2, 4, 8):
            raise ValueError(f"scale must be 2, 4 or 8, got {scale}")
        self.scale = scale
        self.config = dict(scale=scale, channels=channels, layers=layers)
        cin = 5 * scale * scale + 1
        convs = []
        for _ in range(layers - 1):
            convs.append(nn.Conv2d(cin, channels, 3, padding=1))
            cin = channels
        self.body = nn.ModuleList(convs)
        self.out = nn.Conv2d(cin, scale * scale, 3, padding=1)
        _zero_init(self.out)
        self.unshuffle, self.shuffle = nn.PixelUnshuffle(scale), nn.PixelShuffle(scale)

    def forward(self, rgbd: Tensor, base: Tensor | None = None) -> Tensor:
        s = self.scale
        bilinear = upsample_torch(rgbd, s, "bilinear")
        if base is None:
            base = bilinear
        hr = torch.cat([base[:, 3:4], bilinear[:, 3:4], base[:, :3]], 1)
        x = torch.cat([self.unshuffle(hr), rgbd[:, 3:4]], 1)
        for conv in self.body:
            x = F.leaky_relu(conv(x), _SLOPE)
        depth = base[:, 3:4] + self.shuffle(self.out(x))
        return torch.cat([base[:, :3], depth], 1)


# A GuidedSR network's ``base``: (the up-sampled depth its output is added to, the estimates it
# also sees as extra input channels, whether it also gets joint bilateral upsampling's taps to
# re-weigh with its ``pick`` head). "joint_bilateral+bicubic" corrects joint bilateral
# upsampling and also sees the bicubic depth, in a seventh input channel.
SR_BASES = {"bicubic": ("bicubic", (), False), "joint_bilateral": ("joint_bilateral", (), False),
            "joint_bilateral+bicubic": ("joint_bilateral", ("bicubic",), False),
            "joint_bilateral_taps+bicubic": ("joint_bilateral", ("bicubic",), True)}


def _check_base(base: str) -> str:
    if base not in SR_BASES:
        raise ValueError(f"unknown super-resolution base {base!r}; one of {tuple(SR_BASES)}")
    return base


def corrected_base(base: str) -> str:
    """The up-sampled depth a GuidedSR network of this ``base`` adds its output to."""
    return SR_BASES[_check_base(base)][0]


def sr_seen_channels(base: str) -> int:
    """How many of :func:`guided_inputs`'s channels a network of this ``base`` convolves: 6,
    and one more for each extra estimate it sees (7 for ``"joint_bilateral+bicubic"``)."""
    return 6 + len(SR_BASES[_check_base(base)][1])


def sr_input_channels(base: str) -> int:
    """How many channels :func:`guided_inputs` gives a network of this ``base``: the seen ones
    (:func:`sr_seen_channels`) and, for a ``_taps`` base, joint bilateral upsampling's 16 tap
    values and 16 weights (39 for ``"joint_bilateral_taps+bicubic"``)."""
    return sr_seen_channels(base) + (2 * JBU_TAPS if SR_BASES[base][2] else 0)


def guided_inputs(rgb_hr: Tensor, depth_lr_m: Tensor, scale: int, grid: str = "center",
                  mu: Tensor | None = None, base: str = "bicubic") -> tuple[Tensor, Tensor]:
    """The input of :class:`GuidedSR` from colour (B,3,H,W) on 0..255 and low-resolution depth
    (B,1,h,w) in metres without holes, on pixel grid ``grid``. Returns ``(x, mu)``: ``x``
    (B, 6, s*h, s*w) holds colour / 255, the base up-sampled depth (``base``: bicubic, or joint
    bilateral upsampling guided by ``rgb_hr``, :func:`rgbd_repair.core.sampling.joint_bilateral_upsample_torch`)
    and the nearest up-sampled depth at the true positions of that grid in relative units
    ``(d - mu) / (0.1 mu)``, and a constant ``log2(scale) / 3`` channel; base
    ``"joint_bilateral+bicubic"`` adds the bicubic depth as a seventh channel (B, 7, s*h, s*w),
    so that the network can fall back on it where colour edges mislead the joint bilateral
    base; ``mu`` (B,1,1,1) is the
    mean low-resolution depth (or the one given, e.g. the whole frame's when the frame is
    processed in tiles). Relative units make the network's corrections the same size on a 1 m
    table top and a 8 m corridor."""
    corrected, extra, taps = SR_BASES[_check_base(base)]
    if mu is None:
        mu = depth_lr_m.mean(dim=(1, 2, 3), keepdim=True).clamp_min(1e-3)
    unit = 0.1 * mu

    def estimate(method: str) -> Tensor:  # an up-sampled depth, in relative units
        up = (upsample_torch(depth_lr_m, scale, method, grid) if method != "joint_bilateral"
              else joint_bilateral_upsample_torch(depth_lr_m, rgb_hr, scale, grid))
        return (up - mu) / unit

    nearest = upsample_torch(depth_lr_m, scale, "nearest", grid)
    H, W = nearest.shape[-2:]
    if taps:  # written into the input itself (no copies of 32 channels); they give the JBU depth too
        seen = sr_seen_channels(base)
        x = depth_lr_m.new_empty(depth_lr_m.shape[0], seen + 2 * JBU_TAPS, H, W)
        values, weights = x[:, seen : seen + JBU_TAPS], x[:, seen + JBU_TAPS :]
        joint_bilateral_taps(depth_lr_m, rgb_hr, scale, grid, out=(values, weights))
        jbu = torch.where(weights.sum(1, keepdim=True) > 0, (values * weights).sum(1, keepdim=True), nearest)
        values.sub_(mu).div_(unit)
        up = (jbu - mu) / unit
    else:
        up = estimate(corrected)
    code = torch.full_like(up, math.log2(scale) / 3.0)
    chans = torch.cat([rgb_hr[..., :H, :W] / 255.0, up, (nearest - mu) / unit, code, *(estimate(m) for m in extra)], 1)
    if not taps:
        return chans, mu
    x[:, :seen] = chans
    return x, mu


class GuidedSR(nn.Module):
    """Guided depth super-resolution on the full-resolution grid, for any scale and either
    pixel grid (not in the paper; docs/METHOD.md).

    ``forward(x, mu) -> depth``: ``x, mu`` from :func:`guided_inputs`, (B, 6 or 7, H, W) with any H
    and W (padded to a multiple of 4 inside, cropped back); returns (B, 1, H, W) depth in
    metres: the base channel (``base``: bicubic, or joint bilateral upsampling, which
    :func:`guided_inputs` must be given) plus a learned correction, in the relative units of ``x``. The scale and the grid
    enter only through the up-sampled inputs (and the scale channel), so one set of weights
    serves x2, x4 and x8 on both grids. A small UNet: two 3x3 convolutions at full resolution
    on colour and depth, two strided stages to 1/4, ``mid_blocks`` residual 3x3 convolutions
    there, and pixel-shuffle up-sampling added to the skips. The last layer starts at zero, so
    the untrained network returns its base. ``fine_blocks`` > 0 adds that many residual blocks
    at full resolution after the decoder (a 3x3 convolution to twice the first width, leaky
    ReLU, a 3x3 convolution back, started at zero), for the pixel-level placement of edges.

    A ``_taps`` base (docs/METHOD.md, departure 25) adds a ``pick`` head: a 3x3 convolution of
    the last full-resolution features gives one logit per joint bilateral tap, added to the log
    of that tap's joint bilateral weight, and the output is the softmax-weighted average of the
    16 low-resolution samples plus the correction: an adaptive kernel, so that a depth edge is
    placed by choosing samples, whatever the size of the jump. The head starts at zero, where
    the average is joint bilateral upsampling itself and the network computes what its
    ``joint_bilateral+bicubic`` start file does.
    """

    init_kept = ("fine.",)  # parameters rgbd_repair.training.init_from leaves at their own start

    def __init__(self, widths=(16, 32, 64), mid_blocks: int = 3, base: str = "bicubic", fine_blocks: int = 0) -> None:
        super().__init__()
        c0, c1, c2 = widths
        self.base = _check_base(base)
        self.config = dict(widths=list(widths), mid_blocks=mid_blocks, base=base)
        if fine_blocks:  # only when used, so that older files' configuration reads the same
            self.config["fine_blocks"] = fine_blocks
        self.multiple = 4
        self.seen = sr_seen_channels(base)
        self.in0 = nn.Conv2d(self.seen, c0, 3, padding=1)
        self.in1 = nn.Conv2d(c0, c0, 3, padding=1)
        self.down1 = nn.Conv2d(c0, c1, 3, stride=2, padding=1)
        self.conv1 = nn.Conv2d(c1, c1, 3, padding=1)
        self.down2 = nn.Conv2d(c1, c2, 3, stride=2, padding=1)
        self.mid = nn.ModuleList(nn.Conv2d(c2, c2, 3, padding=1) for _ in range(mid_blocks))
        self.up2 = nn.Conv2d(c2, 4 * c1, 1)
        self.dec1 = nn.Conv2d(c1, c1, 3, padding=1)
        self.up1 = nn.Conv2d(c1, 4 * c0, 1)
        self.dec0 = nn.Conv2d(c0, c0, 3, padding=1)
        # full-resolution residual blocks (3x3 to 2 c0 channels and back), the second conv at zero
        self.fine = nn.ModuleList(nn.Sequential(nn.Conv2d(c0, 2 * c0, 3, padding=1), nn.LeakyReLU(_SLOPE),
                                                nn.Conv2d(2 * c0, c0, 3, padding=1)) for _ in range(fine_blocks))
        self.out = nn.Conv2d(c0, 1, 3, padding=1)
        self.pick = nn.Conv2d(c0, JBU_TAPS, 3, padding=1) if SR_BASES[base][2] else None
        _zero_init(self.out, *(block[2] for block in self.fine))
        if self.pick is not None:
            _zero_init(self.pick)

    def _picked(self, x: Tensor, g0: Tensor, h: int, w: int) -> Tensor:
        """The softmax average of the taps (relative units), logits = pick + log(weight)."""
        values = x[:, self.seen : self.seen + JBU_TAPS]
        weights = x[:, self.seen + JBU_TAPS : self.seen + 2 * JBU_TAPS]
        # a weight of 0 (the taps' weights are 0 or at least 1e-8) gets log 1e-30: e^-51 or less
        # of the largest, nothing; capped at e^-60 below the largest: no denormal floats
        logit = self.pick(g0)[:, :, :h, :w] + torch.log(weights.clamp_min(1e-30))
        e = (logit - logit.amax(1, keepdim=True)).clamp_min(-60.0).exp()
        avg = (e * values).sum(1, keepdim=True) / e.sum(1, keepdim=True)
        # where no tap has weight, joint bilateral's nearest fallback (its channel) stays
        return torch.where(weights.amax(1, keepdim=True) > 0, avg, x[:, 3:4])

    def forward(self, x: Tensor, mu: Tensor) -> Tensor:
        h, w = x.shape[-2:]
        ph, pw = (-h) % self.multiple, (-w) % self.multiple
        # unconditional: an exported graph keeps it; the taps (read at h x w) are not copied
        xs = F.pad(x[:, : self.seen], (0, pw, 0, ph), mode="replicate")
        act = lambda t: F.leaky_relu(t, _SLOPE)  # noqa: E731
        f0 = act(self.in1(act(self.in0(xs))))
        f1 = act(self.conv1(act(self.down1(f0))))
        f2 = act(self.down2(f1))
        for conv in self.mid:
            f2 = f2 + act(conv(f2))
        g1 = act(self.dec1(F.pixel_shuffle(self.up2(f2), 2) + f1))
        g0 = act(self.dec0(F.pixel_shuffle(self.up1(g1), 2) + f0))
        for block in self.fine:
            g0 = g0 + block(g0)
        start = x[:, 3:4] if self.pick is None else self._picked(x, g0, h, w)
        y = start + self.out(g0)[:, :, :h, :w]
        return mu * (1.0 + 0.1 * y)
