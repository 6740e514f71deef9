"""The training losses."""

from __future__ import annotations

import numpy as np
import torch

from ..classical.fills import nearest_fill_distance
from ..nn.common import DEPTH_SCALE_M, _mean_measured
from ..nn.error_head import ERROR_QUANTILE


def completion_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, w_valid: float,
                    w_invalid: float, norm: str = "l2") -> torch.Tensor:
    """``w_valid * L(valid) + w_invalid * L(hidden)`` on depth / DEPTH_SCALE_M, with L the mean
    squared (``l2``, the SPEC) or absolute (``l1``) error."""
    diff = (pred - target) / DEPTH_SCALE_M
    err = diff.abs() if norm == "l1" else diff**2
    known = target > 0
    valid = (mask > 0) & known
    hidden = (mask <= 0) & known
    lv = err[valid].mean() if valid.any() else err.sum() * 0
    lh = err[hidden].mean() if hidden.any() else err.sum() * 0
    return w_valid * lv + w_invalid * lh


def masked_loss(diff: torch.Tensor, weight: torch.Tensor, norm: str) -> torch.Tensor:
    """The error ``diff`` (B,1,H,W) over the pixels where ``weight`` (0/1) is set: the mean
    absolute (``l1``) or squared (``l2``) error over every such pixel of the batch, or (``rmse``)
    each sample's root mean squared error averaged over the samples that have such pixels, the
    per-frame RMSE the evaluation reports (squared error weighs the metres-off pixels as the
    measure does, and each sample counts once whatever its number of pixels)."""
    if norm == "rmse":
        n = weight.sum((1, 2, 3))
        mse = (diff**2 * weight).sum((1, 2, 3)) / n.clamp_min(1.0)
        has = n > 0
        return torch.sqrt(mse[has] + 1e-8).sum() / has.sum().clamp_min(1)  # + 1e-8 m^2: a finite gradient at 0
    err = diff.abs() if norm == "l1" else diff**2
    return (err * weight).sum() / weight.sum().clamp_min(1.0)


def sr_loss(pred: torch.Tensor, target: torch.Tensor, w_depth: float = 1.0, norm: str = "l2") -> torch.Tensor:
    """Mean error over the RGB-D channels (normalised form), the depth channel weighted by
    ``w_depth``. ``w_depth = 1`` with ``l2`` is the paper's plain MSE."""
    err = (pred - target).abs() if norm == "l1" else (pred - target) ** 2
    return (err[:, :3].sum(1) + w_depth * err[:, 3]).mean() / (3.0 + w_depth)


def error_head_inputs(depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(nearest, distance)`` of a (B,1,H,W) depth batch: the nearest-valid-pixel fill and each
    pixel's distance to a measured one (:func:`rgbd_repair.classical.fills.nearest_fill_distance`)."""

    pairs = [nearest_fill_distance(d[0].cpu().numpy()) for d in depth]
    near = torch.from_numpy(np.stack([a for a, _ in pairs]))[:, None].to(depth.device)
    dist = torch.from_numpy(np.stack([b for _, b in pairs]))[:, None].to(depth.device)
    return near, dist


def error_head_loss(head, frozen, b: dict[str, torch.Tensor]) -> torch.Tensor:
    """The error head's loss on a completion batch, on the hidden measured pixels, in the
    network's relative units (``0.1 mu``): the squared difference between its first two
    predictions and the absolute errors of the frozen network's fill and of the nearest fill
    (the mean of the absolute error is what a squared loss learns), plus the pinball loss of
    the last two at ``ERROR_QUANTILE`` (what it learns is that percentile)."""

    with torch.no_grad():
        fill = frozen(b["depth"], b["mask"], b["rgb"], b["base"])
        fill = torch.where(b["mask"] > 0, b["depth"], fill)
        near, dist = error_head_inputs(b["depth"])
        err = torch.cat([(fill - b["target"]).abs(), (near - b["target"]).abs()], 1)
        unit = 0.1 * _mean_measured(b["depth"], b["mask"])
    pred = head(b["rgb"], b["mask"], fill, near, dist)
    w = b["scored"].expand_as(err)
    mean = masked_loss((pred[:, :2] - err) / unit, w, "l2")
    q = (err - pred[:, 2:]) / unit  # > 0: the bound was too low
    pinball = (torch.maximum(ERROR_QUANTILE * q, (ERROR_QUANTILE - 1.0) * q) * w).sum() / w.sum().clamp_min(1.0)
    return mean + pinball
