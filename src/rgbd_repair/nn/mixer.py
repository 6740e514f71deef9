"""The fill mixer: each filled pixel a mix of the network's and the classical fills, weighed by
what each is expected to get wrong there, with the expected error of the mix and its 90 % bound."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .common import _mean_measured, shuffle_pyramid

MIX_OUTPUTS = 3  # FillMixer: the mixed fill, its expected absolute error, its 90th percentile


def grid_upsample_torch(x: Tensor, step: int, size) -> Tensor:
    """(B,C,h,w) samples of every ``step``-th pixel -> (B,C,*size): pixel ``(y, x)`` reads ``x`` at
    ``(y / step, x / step)`` bilinearly, the last sample held past it (as
    :func:`rgbd_repair.classical.candidates.grid_upsample`). The last sample is repeated once and
    the corners aligned, so that the graph exports with dynamic sizes."""
    if step == 1:
        return x[:, :, : size[0], : size[1]]
    h, w = x.shape[-2:]
    x = F.pad(x, (0, 1, 0, 1), mode="replicate")
    y = F.interpolate(x, size=(h * step + 1, w * step + 1), mode="bilinear", align_corners=True)
    return y[:, :, : size[0], : size[1]]


class FillMixer(nn.Module):
    """A per-pixel softmax over candidate fills (docs/METHOD.md, departure 31): a network's fill
    and the classical fills of :func:`rgbd_repair.classical.candidates.classical_candidates`
    (Telea, colour propagation) err in different places (on frames of cameras the networks never
    saw, the better of the network and Telea at each pixel is 24-38 % better than either), so a
    small network that reads the colour, the candidates and their differences weighs them per
    pixel, and also predicts the expected absolute error of the mix and its 90th percentile (the
    confidence the Repairer reports and ``max_error`` compares: it replaces the
    :class:`rgbd_repair.nn.error_head.ErrorHead` in a weight set that has a mixer).

    ``forward(rgb, mask, fill, classical, dist) -> (B,3,H,W)`` metres: the mixed fill, its
    expected absolute error and its 90 % bound, at the size of ``fill`` (B,1,H,W), the network's
    estimate in metres (measured pixels put back). Everything else is on the mixer's grid, every
    ``step``-th pixel of the frame (h = ceil(H / step)): ``rgb`` (B,3,h,w) 0..255, ``mask``
    (B,1,h,w) the validity, ``classical`` (B,K-1,h,w) metres the classical fills solved on that
    grid (:data:`rgbd_repair.classical.candidates.MIX_CANDIDATES` order after the network's),
    ``dist`` (B,1,h,w) each grid pixel's distance to the nearest measured grid pixel in frame
    pixels (:func:`rgbd_repair.classical.candidates.grid_distance`).

    The network runs on the grid (4: 160x120 for a 640x480 frame, a sixteenth of the arithmetic);
    its softmax weights and error outputs and the classical fills are up-sampled bilinearly
    (:func:`grid_upsample_torch`), and the mix is formed at full resolution, ``w_0 fill + sum_k
    w_k classical_k``: a convex combination at each pixel, never outside the candidates' range.
    Measured pixels get the mix too: the Repairer puts the measured depth back. Depth enters in
    relative units ``(d - mu) / (0.1 mu)`` (:meth:`unit`), each classical fill also as its
    difference to the network's; distances to the nearest measured pixel and to the image edge
    divided by 64 and clipped at 4. Strided stages to 1/2**len(widths) of the grid,
    ``mid_blocks`` residual blocks there, pixel-shuffle decoding with skips. The untrained mixer
    gives the network's fill the weight ``1 / (1 + (K-1) exp(-start_logit))`` (0.91) at every
    pixel (its output layer starts at zero, the network's logit at ``start_logit``): it starts
    near the network alone, not so near that the softmax is saturated (at 0.995, logit 6, the
    weights barely moved in 1,000 steps)."""

    graph_kind = "mixer"

    def __init__(self, widths=(16, 24, 32), mid_blocks: int = 2, candidates: int = 3, step: int = 4,
                 start_logit: float = 3.0) -> None:
        super().__init__()
        self.config = dict(widths=list(widths), mid_blocks=mid_blocks, candidates=candidates, step=step,
                           start_logit=start_logit)
        self.k, self.step = candidates, step
        self.multiple = 2 ** len(widths)
        cin = 3 + 1 + candidates + (candidates - 1) + 2
        self.down = nn.ModuleList(nn.Conv2d(a, b, 3, stride=2, padding=1) for a, b in zip((cin, *widths[:-1]), widths))
        self.mid = nn.ModuleList(nn.Conv2d(widths[-1], widths[-1], 3, padding=1) for _ in range(mid_blocks))
        self.up = nn.ModuleList(nn.Conv2d(b, 4 * a, 1) for a, b in zip(widths[:-1], widths[1:]))
        self.out = nn.Conv2d(widths[0], 4 * (candidates + 2), 1)  # a 2x2 pixel shuffle to the grid
        with torch.no_grad():  # pixel_shuffle reads channel c * 4 + offset: the network's logit is channels 0-3
            self.out.weight.zero_()
            self.out.bias.zero_()
            self.out.bias[:4] = start_logit

    def unit(self, mask: Tensor, fill: Tensor) -> Tensor:
        """(B,1,1,1) the relative unit ``0.1 mu``: ``mu`` the mean measured depth of the grid
        (``mask`` on the grid, ``fill`` at full resolution), at least 1 cm."""
        s = self.step
        return 0.1 * _mean_measured(fill[:, :, ::s, ::s], mask.to(fill.dtype))

    def grid_outputs(self, rgb: Tensor, mask: Tensor, fill: Tensor, classical: Tensor,
                     dist: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """On the grid: ``(weights (B,K,h,w) softmax, errors (B,2,h,w) metres, unit (B,1,1,1))``."""
        size = fill.shape[-2:]
        s = self.step
        m = mask.to(fill.dtype)
        unit = self.unit(m, fill)
        mu = 10.0 * unit
        c = torch.cat([fill[:, :, ::s, ::s], classical], 1)
        h, w = c.shape[-2:]
        ys = torch.arange(h, dtype=c.dtype, device=c.device).view(1, 1, h, 1) * s
        xs = torch.arange(w, dtype=c.dtype, device=c.device).view(1, 1, 1, w) * s
        edge = torch.minimum(torch.minimum(ys, size[0] - 1 - ys), torch.minimum(xs, size[1] - 1 - xs)).expand_as(m)
        rel = (c - mu) / unit
        x = torch.cat([rgb / 255.0, m, rel, (rel[:, 1:] - rel[:, :1]).clamp(-20, 20),
                       (dist / 64.0).clamp(max=4.0), (edge / 64.0).clamp(max=4.0)], 1)
        g = shuffle_pyramid(x, self.down, self.mid, self.up, self.multiple)
        y = F.pixel_shuffle(self.out(g), 2)[:, :, :h, :w]
        return torch.softmax(y[:, : self.k], 1), unit * F.softplus(y[:, self.k :]), unit

    def forward(self, rgb: Tensor, mask: Tensor, fill: Tensor, classical: Tensor, dist: Tensor,
                grid: bool = False) -> Tensor | tuple[Tensor, Tensor, Tensor]:
        """(B,3,H,W): the mix, its expected absolute error and its bound; with ``grid``,
        :meth:`grid_outputs` (training reads the weights there, through the module's call)."""
        weights, errors, unit = self.grid_outputs(rgb, mask, fill, classical, dist)
        if grid:
            return weights, errors, unit
        return self.compose(weights, errors, fill, classical)

    def compose(self, weights: Tensor, errors: Tensor, fill: Tensor, classical: Tensor) -> Tensor:
        """The full-resolution ``(mix, expected error, bound)`` from :meth:`grid_outputs`' weights
        and errors: they and the classical fills up-sampled bilinearly, the network's fill as it is."""
        up = grid_upsample_torch(torch.cat([weights, errors, classical], 1), self.step, fill.shape[-2:])
        k = self.k
        mixed = up[:, :1] * fill + (up[:, 1:k] * up[:, k + 2 :]).sum(1, keepdim=True)
        return torch.cat([mixed, up[:, k : k + 2]], 1)
