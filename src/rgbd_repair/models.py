"""The three cascaded modules of the method (SPEC 2, 3, 5) as PyTorch modules.

Units at the module boundary:

* :class:`CompletionNet` takes and returns depth in **metres** (0 = missing). Inside, depth is
  divided by :data:`DEPTH_SCALE_M` (10 m, so indoor depth lies in [0, 1]) and the output is
  multiplied back by the same constant: the normalisation is fixed, not per image, so the same
  stored value always means the same distance and the inverse is exact.
* :class:`Refiner` works in metres with colour on 0..255.
* :class:`SuperResolutionNet` works on the *normalised RGB-D* form of :func:`to_rgbd` /
  :func:`from_rgbd`: channels 0-2 colour / 255, channel 3 depth / :data:`DEPTH_SCALE_M`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .baselines import GUIDE_LEVELS
from .ops import (DEFAULT_DEPTH_THRESHOLD, DepthAdaptiveConv2d, JointBilateralFilter, RegionAdaptiveConv2d,
                  depth_adaptive_masks)
from .sampling import JBU_TAPS, joint_bilateral_taps, joint_bilateral_upsample_torch, upsample_torch

__all__ = ["DEPTH_SCALE_M", "push_pull_fill", "CompletionNet", "Refiner", "SuperResolutionNet", "FastGuidedSR",
           "GuidedSR", "GuidedCompletion", "ErrorHead", "guided_inputs", "corrected_base", "sr_input_channels", "sr_seen_channels",
           "SR_BASES",
           "to_rgbd", "from_rgbd", "build_model", "count_parameters"]

DEPTH_SCALE_M = 10.0
_SLOPE = 0.1


def _zero_init(*layers: nn.Module) -> None:
    """Start layers at zero (weight and bias), so that what they feed starts where it was."""
    for m in layers:
        nn.init.zeros_(m.weight)
        nn.init.zeros_(m.bias)


def to_rgbd(rgb: Tensor, depth_m: Tensor) -> Tensor:
    """(B,3,H,W) colour on 0..255 and (B,1,H,W) metres -> (B,4,H,W) normalised RGB-D."""
    return torch.cat([rgb / 255.0, depth_m / DEPTH_SCALE_M], dim=1)


def from_rgbd(rgbd: Tensor) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`to_rgbd`: colour on 0..255 (not rounded) and depth in metres."""
    return rgbd[:, :3] * 255.0, rgbd[:, 3:4] * DEPTH_SCALE_M


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


class _EncoderStage(nn.Module):
    def __init__(self, cin: int, cout: int, k: int) -> None:
        super().__init__()
        self.conv = RegionAdaptiveConv2d(cin, cout, k, stride=2)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x: Tensor, m: Tensor) -> tuple[Tensor, Tensor]:
        y, m = self.conv(x, m)
        return F.leaky_relu(self.bn(y), _SLOPE), m


def _concat(a: Tensor, ma: Tensor, b: Tensor, mb: Tensor) -> tuple[Tensor, Tensor]:
    """Concatenate two feature maps and their masks (1 or per-channel) as a per-channel mask."""
    m = torch.cat([ma.expand(-1, a.shape[1], -1, -1), mb.expand(-1, b.shape[1], -1, -1)], 1)
    return torch.cat([a, b], 1), m


def push_pull_fill(depth: Tensor, mask: Tensor, levels: int = 11) -> Tensor:
    """A parameter-free fill of the holes. Push: average the valid pixels down a pyramid of
    ``levels`` halvings (11 reach a single cell for frames up to 2048 pixels). Pull: from the
    coarsest level up, a cell with any valid pixel keeps its own average, an empty one takes
    the bilinearly up-sampled coarser level. Measured pixels are returned unchanged; any H and W.
    On the validation holes it is within 5% of nearest-valid-pixel fill (0.207 vs 0.197 m)."""
    nums, dens = [depth * mask], [mask]
    for _ in range(levels):
        nums.append(F.avg_pool2d(nums[-1], 2, ceil_mode=True))
        dens.append(F.avg_pool2d(dens[-1], 2, ceil_mode=True))
    filled = nums[-1] / dens[-1].clamp_min(1e-12)
    for num, den in zip(reversed(nums[:-1]), reversed(dens[:-1])):
        up = F.interpolate(filled, size=num.shape[-2:], mode="bilinear", align_corners=False)
        filled = torch.where(den > 0, num / den.clamp_min(1e-12), up)
    return filled


class CompletionNet(nn.Module):
    """UNet of region-adaptive convolutions that fills depth holes (SPEC 2).

    ``forward(depth, mask) -> depth``: (B, 1, H, W) metres and validity (1 = measured), any H
    and W (padded to a multiple of 32 inside, cropped back). The output is the raw network
    estimate everywhere; :class:`rgbd_repair.Repairer` puts the measured pixels back.

    Encoder: AConv1-5 (kernels 7, 5, 3, 3, 3; 16, 32, 64, 128, 128 channels; stride 2) with
    batch norm and LeakyReLU(0.1). Decoder: nearest up-sampling of features and masks,
    concatenation with the encoder skip, 3x3 region-adaptive convolution and LeakyReLU
    (AConv6-9: 128, 64, 64, 16), then up-sampling to full size, concatenation with the input
    depth and its mask, and AConv10 to one channel.

    ``residual=True`` (our default, a deviation from the paper) adds AConv10's output to an
    initial fill ``base`` of the holes, which AConv1 and AConv10 also see as an input channel
    (valid everywhere, beside the masked raw depth); AConv10 starts at zero, so the untrained network returns ``base`` and training learns the correction from
    the depth context. ``forward(depth, mask, base)``: the Repairer and training pass OpenCV's
    Telea inpainting (:func:`rgbd_repair.baselines.inpaint_telea`, the best fast classical fill
    we measured); without ``base`` the parameter-free :func:`push_pull_fill` is used, so the
    graph also runs alone. ``residual=False`` is the paper's form (``base`` is then ignored).
    Measurements behind this: docs/METHOD.md.
    """

    graph_kind, fill, takes_rgb = "completion", "telea", False  # the ONNX graph, its base, its inputs

    def __init__(self, encoder_channels=(16, 32, 64, 128, 128), encoder_kernels=(7, 5, 3, 3, 3),
                 decoder_channels=(128, 64, 64, 16), residual: bool = True) -> None:
        super().__init__()
        assert len(encoder_channels) == len(encoder_kernels) == len(decoder_channels) + 1
        self.config = dict(encoder_channels=list(encoder_channels), encoder_kernels=list(encoder_kernels),
                           decoder_channels=list(decoder_channels), residual=residual)
        self.residual = residual
        self.multiple = 2 ** len(encoder_channels)
        cins = [1 + int(residual), *encoder_channels[:-1]]
        self.encoder = nn.ModuleList(_EncoderStage(ci, co, k) for ci, co, k in zip(cins, encoder_channels, encoder_kernels))
        dec = []
        cin = encoder_channels[-1]
        skips = list(reversed(encoder_channels[:-1]))
        for skip, cout in zip(skips, decoder_channels):
            dec.append(RegionAdaptiveConv2d(cin + skip, cout, 3))
            cin = cout
        self.decoder = nn.ModuleList(dec)
        self.head = RegionAdaptiveConv2d(cin + 1 + int(residual), 1, 3)
        if residual:
            nn.init.zeros_(self.head.weight)

    def forward(self, depth: Tensor, mask: Tensor, base: Tensor | None = None) -> Tensor:
        h, w = depth.shape[-2:]
        ph, pw = (-h) % self.multiple, (-w) % self.multiple
        mask = mask.to(depth.dtype)
        x0 = F.pad(depth * mask / DEPTH_SCALE_M, (0, pw, 0, ph))
        m0 = F.pad(mask, (0, pw, 0, ph))
        coarse = None
        if self.residual:
            coarse = push_pull_fill(x0, m0) if base is None else F.pad(base / DEPTH_SCALE_M, (0, pw, 0, ph))
        feats = []
        x, m = x0, m0
        if self.residual:  # the encoder sees the raw depth (masked) and the fill (valid everywhere)
            x, m = _concat(x0, m0, coarse, torch.ones_like(m0))
        for stage in self.encoder:
            feats.append((x, m))
            x, m = stage(x, m)
        for conv, (sx, sm) in zip(self.decoder, reversed(feats[1:])):
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            m = F.interpolate(m, scale_factor=2.0, mode="nearest")
            x, mc = _concat(x, m, sx, sm)
            x, m = conv(x, mc)
            x = F.leaky_relu(x, _SLOPE)
        x = F.interpolate(x, scale_factor=2.0, mode="nearest")
        m = F.interpolate(m, scale_factor=2.0, mode="nearest")
        x, mc = _concat(x, m, x0, m0)
        if self.residual:
            x, mc = _concat(x, mc, coarse, torch.ones_like(m0))
            y, _ = self.head(x, mc)
            y = y + coarse
        else:
            y, _ = self.head(x, mc)
        return y[:, :, :h, :w] * DEPTH_SCALE_M


class Refiner(nn.Module):
    """Joint bilateral refinement (SPEC 3) as a layer with no learned parameters:
    ``forward(depth, rgb) -> depth`` with depth (B,1,H,W) metres and rgb (B,3,H,W) on 0..255."""

    def __init__(self, window: int = 9, sigma_space: float = 7.0, sigma_range: float = 5.0) -> None:
        super().__init__()
        self.config = dict(window=window, sigma_space=sigma_space, sigma_range=sigma_range)
        self.filter = JointBilateralFilter(window, sigma_space, sigma_range)

    def forward(self, depth: Tensor, rgb: Tensor) -> Tensor:
        return self.filter(depth, rgb)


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
    upsampling (:func:`rgbd_repair.baselines.sr_base`); without ``base`` the input is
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
    :func:`rgbd_repair.baselines.sr_base`). The network sees the full-resolution colour, the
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
    bilateral upsampling guided by ``rgb_hr``, :func:`rgbd_repair.sampling.joint_bilateral_upsample_torch`)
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


def _mean_measured(depth: Tensor, mask: Tensor) -> Tensor:
    """(B,1,1,1) mean measured depth of each image (metres, at least 1 cm)."""
    return ((depth * mask).sum((2, 3), keepdim=True) / mask.sum((2, 3), keepdim=True).clamp_min(1.0)).clamp_min(1e-2)


class GuidedCompletion(nn.Module):
    """Colour-guided depth completion (not in the paper; docs/METHOD.md): the ``default`` v3
    completion network.

    ``forward(depth, mask, rgb, base) -> depth``: (B,1,H,W) metres with 0 in the holes, the
    validity mask (1 = measured), the colour (B,3,H,W) on 0..255 and ``base`` (B,1,H,W) metres,
    the nearest-valid-pixel fill (:func:`rgbd_repair.baselines.initial_fill`); any H and W
    (padded to a multiple of 16 inside, cropped back). The network corrects ``base`` and also
    sees the parameter-free :func:`push_pull_fill` (computed inside the graph). Both fills cost
    the same whatever the holes (about 25 and 5 ms at 640x480), where OpenCV Telea's cost grows
    from 107 to 452 ms between 17% and 91% missing. Depth enters in relative units
    ``(d - mu) / (0.1 mu)`` with ``mu`` the mean measured depth of each image, so that a
    correction means the same on a table top and down a corridor; the output is ``base`` plus a
    learned correction in those units, returned in metres (the Repairer puts the measured pixels
    back). A UNet with plain 3x3 convolutions: one layer at full resolution on colour, mask, the
    two fills and the masked depth, strided stages to 1/16 (``widths``), ``mid_blocks`` residual
    convolutions there (a receptive field of about 250 pixels, for large holes), and
    pixel-shuffle up-sampling added to the encoder's features. The last layer starts at zero,
    so the untrained network returns ``base``. About 7.2 GFLOP at 640x480.

    ``step`` k > 1 (``realtime`` v12; docs/METHOD.md, departure 22): the UNet above (the
    *trunk*) runs on every k-th pixel of the full-resolution input (``t[::k, ::k]``), with
    ``base`` the fill of that grid, (B,1,ceil(H/k),ceil(W/k)); a stride-k convolution
    (``stem``) adds every full-resolution pixel of each k x k block to its first layer, and the
    estimate (measured grid pixels put back), interpolated bilinearly to full resolution, gets a
    per-pixel correction of each block from a stride-k transposed convolution (``head``) of the
    trunk's last features. Both start at zero: ``init`` from a step-1 file computes exactly what
    that network computes on every k-th pixel.

    ``fill="nearest+propagation"`` (docs/METHOD.md, departure 29): ``base`` is (B,2,H,W), the
    nearest fill, which the network corrects, and the colour-affinity propagation of the grid it
    reads (``initial_fill(depth, "nearest+propagation", rgb)``), an eighth input channel of the
    first layer; ``init`` from a nearest-fill file starts that channel's weights at zero, so that
    the network starts computing what the file's did. ``fill="nearest+fine_propagation"``:
    the same channel solved one level finer (every 2nd pixel of the grid; measured, not shipped).
    """

    graph_kind, fill, takes_rgb = "completion_guided", "nearest", True

    def __init__(self, widths=(16, 32, 48, 64, 96), mid_blocks: int = 2, step: int = 1, fill: str = "nearest") -> None:
        super().__init__()
        if step not in (1, 2, 4, 8):
            raise ValueError(f"step must be 1, 2, 4 or 8, got {step}")
        if fill not in ("nearest", *GUIDE_LEVELS):
            raise ValueError(f"a GuidedCompletion reads one of {('nearest', *GUIDE_LEVELS)}, not {fill!r}")
        self.config = dict(widths=list(widths), mid_blocks=mid_blocks, step=step)
        if fill != "nearest":  # (files before it name no fill: the nearest)
            self.config["fill"] = fill
        self.step, self.fill = step, fill
        self.base_channels = 1 + fill.count("+")  # base's channels: the fill corrected, then the guides
        self.multiple = 2 ** (len(widths) - 1)
        self.inp = nn.Conv2d(6 + self.base_channels, widths[0], 3, padding=1)
        self.down = nn.ModuleList(nn.Conv2d(a, b, 3, stride=2, padding=1) for a, b in zip(widths[:-1], widths[1:]))
        self.enc = nn.ModuleList(nn.Conv2d(c, c, 3, padding=1) for c in widths[2:-1])  # levels 1/4 .. 1/8
        self.mid = nn.ModuleList(nn.Conv2d(widths[-1], widths[-1], 3, padding=1) for _ in range(mid_blocks))
        self.up = nn.ModuleList(nn.Conv2d(b, 4 * a, 1) for a, b in zip(widths[:-1], widths[1:]))
        self.dec = nn.ModuleList(nn.Conv2d(c, c, 3, padding=1) for c in widths[1:-1])  # levels 1/2 .. 1/8
        self.out = nn.Conv2d(widths[0], 1, 3, padding=1)
        zero = [self.out]
        if step > 1:  # each step x step block of full-resolution pixels in, and a block out
            self.stem = nn.Conv2d(5, widths[0], step, stride=step)
            self.head = nn.ConvTranspose2d(widths[0], 1, step, stride=step)
            zero += [self.stem, self.head]
        _zero_init(*zero)

    def trunk(self) -> "GuidedCompletion":
        """The network without ``stem`` and ``head``: a ``step`` 1 network of the same weights,
        for a grid finer than ``step`` (the Repairer's on frames smaller than 640x480)."""
        net = GuidedCompletion(self.config["widths"], self.config["mid_blocks"], fill=self.fill)
        net.load_state_dict({k: v for k, v in self.state_dict().items() if not k.startswith(("stem.", "head."))})
        return net.to(next(self.parameters()).device).train(self.training)

    def forward(self, depth: Tensor, mask: Tensor, rgb: Tensor, base: Tensor) -> Tensor:
        if self.step > 1:
            return self._forward_blocks(depth, mask, rgb, base)
        y, _, mu = self._trunk(depth, mask, rgb, base)
        return mu * (1.0 + 0.1 * y)

    def _forward_blocks(self, depth: Tensor, mask: Tensor, rgb: Tensor, base: Tensor) -> Tensor:
        """``step`` > 1 (see the class): the trunk on the grid, ``stem`` in, ``head`` out."""
        s, (h, w) = self.step, depth.shape[-2:]
        mask = mask.to(depth.dtype)
        grid = lambda t: t[:, :, ::s, ::s]  # noqa: E731
        # the mean over every measured pixel, so that a grid without one is still well posed
        mu = _mean_measured(depth, mask)
        gd, gm = grid(depth), grid(mask)
        y, g, mu = self._trunk(gd, gm, grid(rgb), base, extra=self.stem_features(depth, mask, rgb, mu), mu=mu)
        coarse = torch.where(gm > 0, gd, mu * (1.0 + 0.1 * y))
        out = upsample_torch(coarse, s, "bilinear", "corner") + (0.1 * mu) * self.head_blocks(g[:, :, : gd.shape[2], : gd.shape[3]])
        return out[:, :, :h, :w]

    def stem_features(self, depth: Tensor, mask: Tensor, rgb: Tensor, mu: Tensor) -> Tensor:
        """``stem`` of the full-resolution colour / 255, mask and depth in relative units
        (``(d - mu) / (0.1 mu)`` where measured, 0 elsewhere), replicate-padded to a multiple of
        ``step``: the same linear map written per input, ``W_rgb * rgb / 255 + (W_m - 10 W_d) *
        mask + (10 / mu) W_d * d``, so that no full-resolution channel is computed or stacked
        (3 ms of 640x480 elementwise work)."""
        s, (h, w) = self.step, depth.shape[-2:]
        pad = lambda t: F.pad(t, (0, (-w) % s, 0, (-h) % s), mode="replicate")  # noqa: E731  (% only: dynamic in ONNX)
        W, b = self.stem.weight, self.stem.bias.view(1, -1, 1, 1)
        wr, wm, wd = W[:, :3], W[:, 3:4], W[:, 4:5]
        return (F.conv2d(pad(rgb), wr * (1.0 / 255.0), stride=s) + F.conv2d(pad(mask), wm - 10.0 * wd, stride=s)
                + (10.0 / mu) * F.conv2d(pad(depth), wd, stride=s) + b)

    def head_blocks(self, g: Tensor) -> Tensor:
        """``head`` (a transposed convolution whose kernel is its stride) written as a 1x1
        convolution to ``step``**2 channels and a pixel shuffle: the same values, 5x faster on
        the CPU (0.5 against 2.5 ms at 640x480)."""
        s, W = self.step, self.head.weight  # (C, 1, s, s)
        return F.pixel_shuffle(F.conv2d(g, W.permute(1, 2, 3, 0).reshape(s * s, -1, 1, 1)), s) + self.head.bias.view(1, -1, 1, 1)

    def _trunk(self, depth: Tensor, mask: Tensor, rgb: Tensor, base: Tensor, extra=None, mu=None):
        """The UNet on one grid: ``(y, g, mu)``, the corrected fill in relative units, the last
        features (padded to a multiple of ``multiple``) and the mean measured depth. ``extra``
        (the grid's size) is added to the first layer; ``mu`` None: that of this grid."""
        h, w = depth.shape[-2:]
        mask = mask.to(depth.dtype)
        smooth = push_pull_fill(depth * mask, mask)
        mu = _mean_measured(depth, mask) if mu is None else mu
        unit = 0.1 * mu
        rel = (base - mu) / unit
        b = rel[:, :1]  # the fill corrected; any further channels (guides) are read last
        guides = [rel[:, 1:]] if self.base_channels > 1 else []
        x = torch.cat([rgb / 255.0, mask, b, (smooth - mu) / unit, mask * (depth - mu) / unit, *guides], 1)
        ph, pw = (-h) % self.multiple, (-w) % self.multiple
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")  # unconditional: an exported graph keeps it
        act = lambda t: F.leaky_relu(t, _SLOPE)  # noqa: E731
        first = self.inp(x)
        if extra is not None:
            first = first + F.pad(extra, (0, pw, 0, ph), mode="replicate")
        feats = [act(first)]
        for i, down in enumerate(self.down):
            f = act(down(feats[-1]))
            if 1 <= i < 1 + len(self.enc):
                f = act(self.enc[i - 1](f))
            feats.append(f)
        g = feats[-1]
        for conv in self.mid:
            g = g + act(conv(g))
        for i in reversed(range(len(self.up))):
            g = F.pixel_shuffle(self.up[i](g), 2) + feats[i]
            g = act(self.dec[i - 1](g)) if i >= 1 else act(g)
        return b + self.out(g)[:, :, :h, :w], g, mu


ERROR_CHANNELS = 4  # ErrorHead: E|e| of the network's fill, of the nearest fill, then the 90th percentile of each
ERROR_QUANTILE = 0.9


class ErrorHead(nn.Module):
    """The expected absolute error of each filled pixel (docs/METHOD.md): a small
    network beside a completion network that predicts, per pixel, E|fill - truth| in metres of
    two fills, the completion network's and the nearest-valid-pixel fill it corrects, so that
    the Repairer can report a confidence for every filled pixel, drop fills above a bound and
    fall back to the nearest fill where the network is expected to do worse.

    ``forward(rgb, mask, fill, nearest, dist) -> (B,4,H,W)`` metres: the expected absolute
    error of the network's fill and of the nearest fill, then the 90th percentile of each (an
    error bound that 9 fills in 10 stay within, for ``max_error``); colour (B,3,H,W) on 0..255,
    the validity mask, the network's fill and the nearest fill (metres), and the distance of each
    pixel to the nearest measured one (pixels). Depth enters in the completion network's
    relative units ``(d - mu) / (0.1 mu)``, distances to the nearest measured pixel and to the
    image edge divided by 64 and clipped at 4; strided stages to 1/8 (``widths``), a residual
    block there, pixel-shuffle decoding with skips, and a softplus output times ``0.1 mu``: an
    error in the network's own units, so that the same error means the same near and far."""

    graph_kind = "error_head"

    def __init__(self, widths=(16, 24, 32)) -> None:
        super().__init__()
        self.config = dict(widths=list(widths))
        self.multiple = 2 ** len(widths)
        self.down = nn.ModuleList(nn.Conv2d(a, b, 3, stride=2, padding=1) for a, b in zip((9, *widths[:-1]), widths))
        self.mid = nn.Conv2d(widths[-1], widths[-1], 3, padding=1)
        self.up = nn.ModuleList(nn.Conv2d(b, 4 * a, 1) for a, b in zip(widths[:-1], widths[1:]))
        self.out = nn.Conv2d(widths[0], 4 * ERROR_CHANNELS, 1)  # a 2x2 pixel shuffle to full resolution

    def forward(self, rgb: Tensor, mask: Tensor, fill: Tensor, nearest: Tensor, dist: Tensor) -> Tensor:
        h, w = fill.shape[-2:]
        mask = mask.to(fill.dtype)
        mu = _mean_measured(nearest, mask)
        unit = 0.1 * mu
        ys = torch.arange(h, dtype=fill.dtype, device=fill.device).view(1, 1, h, 1)
        xs = torch.arange(w, dtype=fill.dtype, device=fill.device).view(1, 1, 1, w)
        edge = torch.minimum(torch.minimum(ys, h - 1 - ys), torch.minimum(xs, w - 1 - xs)).expand_as(fill)
        a, b = (fill - mu) / unit, (nearest - mu) / unit
        x = torch.cat([rgb / 255.0, mask, a, b, (a - b).clamp(-20, 20), (dist / 64.0).clamp(max=4.0),
                       (edge / 64.0).clamp(max=4.0)], 1)
        ph, pw = (-h) % self.multiple, (-w) % self.multiple
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        act = lambda t: F.leaky_relu(t, _SLOPE)  # noqa: E731
        feats = []
        for down in self.down:
            x = act(down(x))
            feats.append(x)
        g = feats[-1] + act(self.mid(feats[-1]))
        for i in reversed(range(len(self.up))):
            g = act(F.pixel_shuffle(self.up[i](g), 2) + feats[i])
        y = F.pixel_shuffle(self.out(g), 2)[:, :, :h, :w]
        return unit * F.softplus(y)


_ARCHS = {"completion": CompletionNet, "completion_guided": GuidedCompletion, "sr": SuperResolutionNet, "sr_fast": FastGuidedSR, "sr_guided": GuidedSR,
          "refiner": Refiner, "error_head": ErrorHead}


def build_model(arch: str, **kwargs) -> nn.Module:
    """Build a model by architecture name (``completion``, ``sr``, ``sr_fast``, ``refiner``) and arguments."""
    if arch not in _ARCHS:
        raise ValueError(f"unknown architecture {arch!r}; one of {sorted(_ARCHS)}")
    return _ARCHS[arch](**kwargs)
