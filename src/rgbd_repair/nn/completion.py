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

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..classical.fills import GUIDE_LEVELS
from ..classical.pushpull import push_pull_fill
from ..core.sampling import upsample_torch
from .common import (
    _SLOPE,
    DEPTH_SCALE_M,
    _concat,
    _EncoderStage,
    _mean_measured,
    _zero_init,
)
from .ops import JointBilateralFilter, RegionAdaptiveConv2d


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
    Telea inpainting (:func:`rgbd_repair.classical.fills.inpaint_telea`, the best fast classical fill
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


class GuidedCompletion(nn.Module):
    """Colour-guided depth completion (not in the paper; docs/METHOD.md): the ``default`` v3
    completion network.

    ``forward(depth, mask, rgb, base) -> depth``: (B,1,H,W) metres with 0 in the holes, the
    validity mask (1 = measured), the colour (B,3,H,W) on 0..255 and ``base`` (B,1,H,W) metres,
    the nearest-valid-pixel fill (:func:`rgbd_repair.classical.fills.initial_fill`); any H and W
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
