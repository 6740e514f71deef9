"""The error head: the expected error of each fill and its 90 % bound."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .common import _mean_measured, shuffle_pyramid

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
        g = shuffle_pyramid(x, self.down, [self.mid], self.up, self.multiple)
        y = F.pixel_shuffle(self.out(g), 2)[:, :, :h, :w]
        return unit * F.softplus(y)
