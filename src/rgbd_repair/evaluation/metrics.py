"""Depth metrics: the paper's and the field's. All take float metres; ``gt <= 0`` is never scored.

* :func:`depth_errors`: RMSE and MAE (m), REL, delta < 1.25, 1.25^2, 1.25^3 over a region.
* :func:`region_errors`: the same on the hidden pixels, the observed pixels and all pixels.
* :func:`normalised_mae`: the paper's completion error, MAE of depth scaled to [0, 1] by the
  reference's min..max valid depth of the frame.
* :func:`psnr`: ``10 log10(peak^2 / MSE)`` with a stated peak (default 10 m, the depth scale).
* :func:`rmse_cm_cropped`: the guided-SR literature's NYU-v2 score, RMSE in cm after a 6-pixel
  border crop. :func:`middlebury_disparity_rmse`: RMSE on Middlebury's 0..255 disparity scale.
* :func:`summarise`: average, max and min of per-frame values.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..io.depth import MIDDLEBURY_FOCAL_BASELINE_MM

METRICS = ("rmse", "mae", "rel", "delta1", "delta2", "delta3")


def depth_errors(pred: np.ndarray, gt: np.ndarray, region: np.ndarray | None = None) -> dict[str, float]:
    """Errors over ``region & (gt > 0)``; NaN metrics (and count 0) when the region is empty.
    A predicted 0 (still missing) counts with its full error."""
    valid = gt > 0 if region is None else region & (gt > 0)
    n = int(valid.sum())
    if n == 0:
        return {**{k: float("nan") for k in METRICS}, "count": 0}
    p = pred[valid].astype(np.float64)
    g = gt[valid].astype(np.float64)
    err = p - g
    ratio = np.maximum(p / g, g / np.maximum(p, 1e-9))
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mae": float(np.mean(np.abs(err))),
        "rel": float(np.mean(np.abs(err) / g)),
        "delta1": float(np.mean(ratio < 1.25)),
        "delta2": float(np.mean(ratio < 1.25**2)),
        "delta3": float(np.mean(ratio < 1.25**3)),
        "count": n,
    }


def region_errors(pred: np.ndarray, gt: np.ndarray, hidden: np.ndarray) -> dict[str, dict[str, float]]:
    """:func:`depth_errors` on the hidden pixels, the observed (not hidden) pixels, and all."""
    return {"hidden": depth_errors(pred, gt, hidden), "observed": depth_errors(pred, gt, ~hidden),
            "all": depth_errors(pred, gt)}


def normalised_mae(pred: np.ndarray, gt: np.ndarray, region: np.ndarray | None = None) -> float:
    """The paper's completion error: MAE after mapping the reference's valid min..max to 0..1."""
    valid = gt > 0 if region is None else region & (gt > 0)
    if not valid.any():
        return float("nan")
    g = gt[gt > 0]
    lo, hi = float(g.min()), float(g.max())
    span = max(hi - lo, 1e-6)
    return float(np.mean(np.abs((pred[valid] - gt[valid]) / span)))


def psnr(pred: np.ndarray, gt: np.ndarray, region: np.ndarray | None = None, peak: float = 10.0) -> float:
    """PSNR in dB with ``peak`` in the units of the arrays (10 m by default)."""
    valid = gt > 0 if region is None else region & (gt > 0)
    mse = float(np.mean((pred[valid].astype(np.float64) - gt[valid]) ** 2))
    return float("inf") if mse == 0 else float(10.0 * np.log10(peak**2 / mse))


def _crop(a: np.ndarray, border: int) -> np.ndarray:
    return a[border:-border, border:-border] if border else a


def rmse_cm_cropped(pred: np.ndarray, gt: np.ndarray, border: int = 6) -> float:
    """RMSE in centimetres over valid reference pixels after cropping ``border`` pixels."""
    return 100.0 * depth_errors(_crop(pred, border), _crop(gt, border))["rmse"]


def middlebury_disparity_rmse(pred: np.ndarray, gt: np.ndarray, dmin: int, border: int = 6) -> float:
    """RMSE on the stored 0..255 disparity scale (value = f*B / depth - dmin)."""
    p, g = _crop(pred, border).astype(np.float64), _crop(gt, border).astype(np.float64)
    valid = g > 0
    to_disp = lambda d: MIDDLEBURY_FOCAL_BASELINE_MM / np.maximum(d * 1000.0, 1e-6) - dmin  # noqa: E731
    dp = np.where(p > 0, to_disp(p), 0.0)
    return float(np.sqrt(np.mean((dp[valid] - to_disp(g[valid])) ** 2)))


def summarise(values: list[float]) -> dict[str, float]:
    """Average, max and min over frames (NaNs ignored)."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "max": float("nan"), "min": float("nan")}
    return {"mean": float(v.mean()), "max": float(v.max()), "min": float(v.min())}


BORDER_BAND_PX = 48   # the yardstick's border band: pixels within this distance of an image edge


DEPTH_EDGE_PX = 16    # and its depth-edge zone: pixels within this distance of a depth discontinuity


def border_band(shape: tuple[int, int], width: int = BORDER_BAND_PX) -> np.ndarray:
    """True within ``width`` pixels of an image edge."""
    m = np.ones(shape, bool)
    m[width:-width, width:-width] = False
    return m


def depth_edges(depth: np.ndarray, min_jump_m: float = 0.1, rel_jump: float = 0.05) -> np.ndarray:
    """Both sides of a depth discontinuity of ``depth`` (metres, 0 = missing): 4-neighbours,
    both measured, whose depths differ by more than ``max(min_jump_m, rel_jump * depth)`` (a
    table's edge against the floor, a cubicle wall against the corridor behind it). The edges of
    missing regions are not counted: every hole would be one."""
    d = depth.astype(np.float32)
    valid = d > 0
    edge = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a, b = (d[:-1], d[1:]) if axis == 0 else (d[:, :-1], d[:, 1:])
        va, vb = (valid[:-1], valid[1:]) if axis == 0 else (valid[:, :-1], valid[:, 1:])
        jump = np.abs(a - b) > np.maximum(min_jump_m, rel_jump * np.minimum(a, b))
        e = va & vb & jump
        if axis == 0:
            edge[:-1] |= e
            edge[1:] |= e
        else:
            edge[:, :-1] |= e
            edge[:, 1:] |= e
    return edge


def near(mask: np.ndarray, radius: int) -> np.ndarray:
    """True within ``radius`` pixels (Euclidean) of a True pixel of ``mask``."""

    if not mask.any():
        return np.zeros(mask.shape, bool)
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    return dist <= radius


ERROR_BOUNDS_M = (0.01, 0.02, 0.05, 0.1, 0.2)  # the bounds the confidence's calibration is read at


def error_calibration(pred: np.ndarray, err: np.ndarray, bounds=ERROR_BOUNDS_M) -> dict[str, float]:
    """For each bound B (metres): ``kept_<cm>`` the fraction of fills whose predicted error is
    at most B, and ``within_<cm>`` the fraction of those whose true absolute error is at most B."""
    res = {}
    for bnd in bounds:
        kept = pred <= bnd
        cm = f"{100 * bnd:g}cm"
        res[f"kept_{cm}"] = float(kept.mean()) if pred.size else float("nan")
        res[f"within_{cm}"] = float((err[kept] <= bnd).mean()) if kept.any() else float("nan")
    return res
