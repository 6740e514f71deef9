"""What every network shares: the RGB-D tensor layout, initialisation, masked means."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .ops import RegionAdaptiveConv2d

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


def _mean_measured(depth: Tensor, mask: Tensor) -> Tensor:
    """(B,1,1,1) mean measured depth of each image (metres, at least 1 cm)."""
    return ((depth * mask).sum((2, 3), keepdim=True) / mask.sum((2, 3), keepdim=True).clamp_min(1.0)).clamp_min(1e-2)


def shuffle_pyramid(x: Tensor, down, mids, up, multiple: int) -> Tensor:
    """The small pyramid of the error head and the fill mixer: ``x`` replicate-padded to a
    multiple of ``multiple``, strided convolutions ``down`` (each kept as a skip), residual blocks
    ``mids`` at the coarsest stage, 1x1 convolutions ``up`` each followed by a 2x2 pixel shuffle
    and the skip of its stage; LeakyReLU(0.1) after each. Returns the features of the first
    stage (half the padded input's size)."""
    h, w = x.shape[-2:]
    x = F.pad(x, (0, (-w) % multiple, 0, (-h) % multiple), mode="replicate")
    act = lambda t: F.leaky_relu(t, _SLOPE)  # noqa: E731
    feats = []
    for conv in down:
        x = act(conv(x))
        feats.append(x)
    g = feats[-1]
    for mid in mids:
        g = g + act(mid(g))
    for i in reversed(range(len(up))):
        g = act(F.pixel_shuffle(up[i](g), 2) + feats[i])
    return g
