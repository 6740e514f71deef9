"""The method's three operators, batch-first (B, C, H, W), any H and W, differentiable.

Each is a function plus a thin :class:`torch.nn.Module` (the kornia layout):

* :func:`region_adaptive_conv2d` / :class:`RegionAdaptiveConv2d` (SPEC 1): a convolution that
  averages over the valid pixels of each window only, and grows the validity mask.
* :func:`depth_adaptive_masks`, :func:`depth_adaptive_conv2d` / :class:`DepthAdaptiveConv2d`
  (SPEC 4): a convolution whose window keeps only the neighbours of similar depth to the centre.
* :func:`joint_bilateral_filter` / :class:`JointBilateralFilter` (SPEC 3): colour-guided depth
  smoothing that never mixes across colour edges and ignores missing depth.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

EPS = 1e-5


_MIN_WEIGHT = 1e-12


# Neighbours whose normalised depth differs from the centre's by less than this enter a
# depth-adaptive window. The paper's Gaussian/threshold pair equals 0.0088 on depth scaled to
# [0, 1] per image; our super-resolution input scales depth by a fixed 10 m (0.0088 would be
# 8.8 cm), and neighbours of a low-resolution pixel lie ``scale`` full-resolution pixels apart,
# so a slanted floor already differs by more. 0.02 (20 cm) keeps such surfaces whole and still
# separates objects from their background.
DEFAULT_DEPTH_THRESHOLD = 0.02


def _pair(v: int | tuple[int, int]) -> tuple[int, int]:
    return (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))


def region_adaptive_conv2d(
    x: Tensor,
    mask: Tensor,
    weight: Tensor,
    bias: Tensor | None = None,
    stride: int | tuple[int, int] = 1,
    padding: int | tuple[int, int] = 0,
    eps: float = EPS,
) -> tuple[Tensor, Tensor]:
    """Region-adaptive convolution (SPEC 1).

    ``y(p) = bias + sum_q m(q) w(q) x(q) / (eps + sum_q m(q))`` over each window, zero padding
    counting as invalid; ``new_mask(p) = 1`` where any pixel of the window was valid. Where no
    pixel was valid, ``y = bias``.

    Args:
        x: (B, C, H, W) features.
        mask: (B, 1, H, W) validity of 0/1, or (B, C, H, W) per channel (after concatenating
            features with different masks); then the window count is the per-channel mean.
        weight: (O, C, kh, kw). bias: (O,) or None.

    Returns:
        ``(y, new_mask)`` with y (B, O, H', W') and new_mask (B, 1, H', W').
    """
    if mask.shape[1] not in (1, x.shape[1]):
        raise ValueError(f"mask must have 1 or {x.shape[1]} channels, got {mask.shape[1]}")
    stride, padding = _pair(stride), _pair(padding)
    num = F.conv2d(x * mask, weight, None, stride, padding)
    m1 = mask if mask.shape[1] == 1 else mask.mean(dim=1, keepdim=True)
    ones = torch.ones((1, 1, weight.shape[2], weight.shape[3]), dtype=m1.dtype, device=m1.device)
    count = F.conv2d(m1, ones, None, stride, padding)
    y = num / (count + eps)
    if bias is not None:
        y = y + bias.view(1, -1, 1, 1)
    new_mask = (count > 0).to(x.dtype)
    return y, new_mask


class RegionAdaptiveConv2d(nn.Module):
    """Module form of :func:`region_adaptive_conv2d`; ``forward(x, mask) -> (y, new_mask)``.
    ``padding=None`` means ``kernel_size // 2`` (same size at stride 1, ceil(H / 2) at stride 2)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1,
                 padding: int | None = None, bias: bool = True) -> None:
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size, self.stride = kernel_size, stride
        self.padding = kernel_size // 2 if padding is None else padding
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def forward(self, x: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        return region_adaptive_conv2d(x, mask, self.weight, self.bias, self.stride, self.padding)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"stride={self.stride}, padding={self.padding}")


def _offsets(k: int) -> list[tuple[int, int]]:
    r = k // 2
    return [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1)]


def depth_adaptive_masks(depth: Tensor, kernel_size: int = 3, threshold: float = DEFAULT_DEPTH_THRESHOLD) -> Tensor:
    """Per-offset neighbour masks for :func:`depth_adaptive_conv2d` (SPEC 4).

    Returns (B, k*k, H, W): channel ``o`` (row-major offsets, dy then dx, each from -k//2 to
    k//2) is 1 where the neighbour at that offset lies inside the image and
    ``|D(neighbour) - D(centre)| < threshold``.
    """
    if depth.shape[1] != 1:
        raise ValueError(f"depth must be (B, 1, H, W), got {tuple(depth.shape)}")
    if kernel_size % 2 != 1:
        raise ValueError("kernel_size must be odd")
    r = kernel_size // 2
    h, w = depth.shape[-2:]
    dp = F.pad(depth, (r, r, r, r))
    inside = F.pad(torch.ones_like(depth), (r, r, r, r))
    out = []
    for dy, dx in _offsets(kernel_size):
        nb = dp[:, :, r + dy : r + dy + h, r + dx : r + dx + w]
        ins = inside[:, :, r + dy : r + dy + h, r + dx : r + dx + w]
        out.append(((nb - depth).abs() < threshold).to(depth.dtype) * ins)
    return torch.cat(out, dim=1)


def depth_adaptive_conv2d(x: Tensor, masks: Tensor, weight: Tensor, bias: Tensor | None = None,
                          eps: float = EPS) -> Tensor:
    """Depth-adaptive convolution (SPEC 4), stride 1, same size.

    ``y(p) = bias + sum_o masks_o(p) * weight[:, :, o] x(p + o) / (eps + sum_o masks_o(p))``.

    Computed without an unfold: one 1x1 convolution produces every offset's contribution
    (k*k*O channels, the same arithmetic as the k x k convolution), which is then shifted,
    masked and summed per offset.
    """
    o_ch, c_in, kh, kw = weight.shape
    if kh != kw or kh % 2 != 1:
        raise ValueError("weight must have an odd square kernel")
    k, r = kh, kh // 2
    if masks.shape[1] != k * k:
        raise ValueError(f"masks must have k*k={k * k} channels, got {masks.shape[1]}")
    h, w = x.shape[-2:]
    w1 = weight.permute(2, 3, 0, 1).reshape(k * k * o_ch, c_in, 1, 1)
    z = F.pad(F.conv2d(x, w1), (r, r, r, r))
    acc = None
    for i, (dy, dx) in enumerate(_offsets(k)):
        zo = z[:, i * o_ch : (i + 1) * o_ch, r + dy : r + dy + h, r + dx : r + dx + w]
        term = zo * masks[:, i : i + 1]
        acc = term if acc is None else acc + term
    y = acc / (masks.sum(dim=1, keepdim=True) + eps)
    if bias is not None:
        y = y + bias.view(1, -1, 1, 1)
    return y


class DepthAdaptiveConv2d(nn.Module):
    """Module form of :func:`depth_adaptive_conv2d`; ``forward(x, masks) -> y``.
    ``.weight`` is (out, in, k, k) as in :class:`torch.nn.Conv2d`."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, bias: bool = True) -> None:
        super().__init__()
        self.in_channels, self.out_channels, self.kernel_size = in_channels, out_channels, kernel_size
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.zeros(out_channels)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def forward(self, x: Tensor, masks: Tensor) -> Tensor:
        return depth_adaptive_conv2d(x, masks, self.weight, self.bias)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}"


def joint_bilateral_filter(depth: Tensor, rgb: Tensor, window: int = 9, sigma_space: float = 7.0,
                           sigma_range: float = 5.0) -> Tensor:
    """Colour-guided joint bilateral filter of depth (SPEC 3).

    ``D'(p) = sum_q Gs(|p-q|) Gr(||I(p)-I(q)||) D(q) / sum_q (same weights)`` over a
    ``window`` x ``window`` neighbourhood, with ``Gs = exp(-|p-q|^2 / (2 sigma_space^2))`` and
    ``Gr = exp(-||I(p)-I(q)||^2 / (2 sigma_range^2))`` (Euclidean over the three channels).
    Missing (0) and out-of-image neighbours get weight 0; a pixel with no valid neighbour (total
    weight below 1e-12, which colour differences of more than about 37 levels reach) stays 0.

    Args:
        depth: (B, 1, H, W) metres, 0 = missing. rgb: (B, 3, H, W) on 0..255.
    """
    if depth.shape[1] != 1 or rgb.shape[1] != 3 or depth.shape[-2:] != rgb.shape[-2:] or depth.shape[0] != rgb.shape[0]:
        raise ValueError(f"need depth (B,1,H,W) and rgb (B,3,H,W) of one size, got {tuple(depth.shape)} and {tuple(rgb.shape)}")
    if window % 2 != 1:
        raise ValueError("window must be odd")
    r = window // 2
    h, w = depth.shape[-2:]
    valid = (depth > 0).to(depth.dtype)
    src = torch.cat([depth * valid, valid], 1)  # numerator and denominator accumulate together
    acc = src.clone()  # centre weight is Gs(0) * Gr(0) = 1
    # colour scaled so that its squared distance is already ||I(p)-I(q)||^2 / (2 sigma_range^2)
    g = rgb.to(depth.dtype) * (1.0 / (math.sqrt(2.0) * sigma_range))
    # The weight of the pair (p, p + o) equals that of (p + o, p): each unordered pair of pixels
    # is weighed once, for half of the offsets, and accumulated into both ends in place
    # (measured at 640x480: 35 ms against 47 ms for separate numerator and denominator sums).
    for dy, dx in _offsets(window):
        if (dy, dx) <= (0, 0):
            continue
        ya, yb = max(0, -dy), h - max(0, dy)
        xa, xb = max(0, -dx), w - max(0, dx)
        if ya >= yb or xa >= xb:
            continue
        here = (..., slice(ya, yb), slice(xa, xb))
        there = (..., slice(ya + dy, yb + dy), slice(xa + dx, xb + dx))
        # the exponent is capped at -60: exp(-60) ~ 1e-26 is zero against the centre's weight 1,
        # while the denormal floats below ~1e-38 that real colour differences would produce run
        # ten times slower on x86 (measured: 88 ms against 35 ms on a TUM frame)
        wgt = (g[here] - g[there]).square_().sum(dim=1, keepdim=True).clamp_max_(60.0).neg_().exp_()
        gs = math.exp(-(dy * dy + dx * dx) / (2.0 * sigma_space**2))
        acc[here].addcmul_(wgt, src[there], value=gs)
        acc[there].addcmul_(wgt, src[here], value=gs)
    num, den = acc[:, :1], acc[:, 1:]
    ok = den > _MIN_WEIGHT
    return torch.where(ok, num / torch.where(ok, den, torch.ones_like(den)), torch.zeros_like(num))


class JointBilateralFilter(nn.Module):
    """Module form of :func:`joint_bilateral_filter` (no learned parameters);
    ``forward(depth, rgb) -> depth``."""

    def __init__(self, window: int = 9, sigma_space: float = 7.0, sigma_range: float = 5.0) -> None:
        super().__init__()
        self.window, self.sigma_space, self.sigma_range = window, sigma_space, sigma_range

    def forward(self, depth: Tensor, rgb: Tensor) -> Tensor:
        return joint_bilateral_filter(depth, rgb, self.window, self.sigma_space, self.sigma_range)

    def extra_repr(self) -> str:
        return f"window={self.window}, sigma_space={self.sigma_space}, sigma_range={self.sigma_range}"
