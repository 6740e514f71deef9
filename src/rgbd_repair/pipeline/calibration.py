"""The error bound's calibration: the 90 % bound mapped so that the kept fills are within it as often as promised."""

from __future__ import annotations

import numpy as np

BOUND_GRID_M = (0.01, 0.02, 0.03, 0.05, 0.07, 0.10, 0.15, 0.20, 0.30, 0.50, 1.0)  # metres


BOUND_TARGET = 0.92  # of the kept fills within the bound: the aim 90 %, 2 points of margin for frames not seen


def fit_bound_calibration(error: np.ndarray, bound: np.ndarray, grid=BOUND_GRID_M,
                          target: float = BOUND_TARGET) -> list[list[float]]:
    """Knots ``[bounds, calibrated bounds]`` for :class:`Repairer` ``bound_calibration``, from
    fills' true absolute errors and their error-head bounds (metres, one entry per filled pixel of
    frames the network never trained on): for each M of ``grid``, the largest threshold t(M) on the
    bound such that at least ``target`` of the fills with bound <= t(M) are within M; the knots
    (t(M), M), made increasing, from (0, 0). ``max_error`` M then keeps what t(M) keeps."""
    order = np.argsort(bound, kind="stable")
    bs, es = np.asarray(bound)[order], np.asarray(error)[order]
    kb, kg = [0.0], [0.0]
    n = np.arange(1, len(es) + 1)
    for m in grid:
        ok = np.nonzero(np.cumsum(es <= m) / n >= target)[0]  # the fraction within m of the n smallest bounds
        if not len(ok):
            continue
        t = float(bs[ok[-1]])
        if t > kb[-1] + 1e-6 and m > kg[-1]:
            kb.append(t)
            kg.append(m)
    return [kb, kg]


def apply_bound_calibration(bound: np.ndarray, knots) -> np.ndarray:
    """An error-head bound mapped through knots ``[bounds, calibrated bounds]``: piecewise linear
    through them, proportional beyond the last."""
    b, g = (np.asarray(k, np.float64) for k in knots)
    out = np.interp(bound, b, g)
    far = bound > b[-1]
    out[far] = g[-1] * bound[far] / b[-1]
    return np.where(bound > 0, out, 0.0).astype(np.float32)
