"""The classical fills a mixer weighs against a network's (:class:`rgbd_repair.nn.mixer.FillMixer`).

:func:`classical_candidates` solves OpenCV Telea and the colour-affinity propagation on every
``step``-th pixel (the corner grid of :mod:`rgbd_repair.core.sampling`: sample ``i`` at pixel
``i * step``), which the mixer brings back to full resolution bilinearly (as :func:`grid_upsample`
does); :func:`grid_distance` gives the distance of each grid pixel to the nearest measured one.
The
same function serves training (:class:`rgbd_repair.training.mixing.MixPairs`) and the Repairer,
so that the mixer reads at run time what it was trained on.

Why on a grid: at 640x480 with 14 % holes (one thread), Telea costs 56 ms at full resolution, 16
ms on every 2nd pixel and 2 ms on every 4th; the propagation 42, 6 and 2 ms. On every 4th pixel
the stage fits the speed targets of both weight sets (docs/METHOD.md, departure 31).
"""

from __future__ import annotations

import cv2
import numpy as np

from .fills import inpaint_telea
from .propagation import colour_propagation

MIX_CANDIDATES = ("network", "telea", "propagation")  # the mixer's candidates, in this order

MIX_GRID = 4  # the classical candidates' and the mixer's grid step on a 640x480 frame (finer on a smaller one)

MIX_LEVEL = 1  # the propagation's exact solve one halving below that grid: 80x60 cells, as ``default``'s channel

MIX_TELEA_RADIUS = 2  # Telea's neighbourhood on that grid (8 pixels of the frame): 2-3x faster than 5 there


def grid_upsample(a: np.ndarray, step: int, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear interpolation of ``a`` (h x w or h x w x C, every ``step``-th pixel of a frame of
    ``shape``) to that frame: pixel ``(y, x)`` reads ``a`` at ``(y / step, x / step)``, the last
    sample held past it (OpenCV's warpAffine; its 1/32-pixel weights are exact for steps 1, 2, 4
    and 8). :class:`rgbd_repair.nn.mixer.FillMixer` up-samples its weights the same way."""
    if step == 1:
        return np.ascontiguousarray(a, dtype=np.float32)
    m = np.array([[1.0 / step, 0, 0], [0, 1.0 / step, 0]], np.float64)
    return cv2.warpAffine(np.ascontiguousarray(a, dtype=np.float32), m, (shape[1], shape[0]),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def grid_distance(depth: np.ndarray, step: int) -> np.ndarray:
    """Each pixel of the ``step``-th-pixel grid of ``depth``: its distance to the nearest measured
    grid pixel, in full-resolution pixels (OpenCV's 5x5 chamfer transform; 0 where measured, and
    everywhere when nothing is)."""
    valid = depth[::step, ::step] > 0
    if valid.all() or not valid.any():
        return np.zeros(valid.shape, np.float32)
    return (step * cv2.distanceTransform((~valid).astype(np.uint8), cv2.DIST_L2, 5)).astype(np.float32)


def classical_candidates(depth: np.ndarray, rgb: np.ndarray, step: int) -> np.ndarray:
    """(2, h, w) float32 metres on every ``step``-th pixel (h = ceil(H / step)): Telea
    (:data:`MIX_TELEA_RADIUS`) and the colour propagation (:data:`MIX_LEVEL`, no sweeps) of that
    grid of ``depth`` (metres, 0 = missing) guided by the same grid of ``rgb`` (uint8 H x W x
    3), measured grid pixels kept; a grid without a measured pixel gets the frame's mean
    measured depth everywhere (:class:`rgbd_repair.nn.mixer.FillMixer` up-samples them)."""
    grid, colour = depth[::step, ::step], rgb[::step, ::step]
    if not (grid > 0).any():
        return np.full((2, *grid.shape), float(depth[depth > 0].mean()) if (depth > 0).any() else 0.0, np.float32)
    return np.stack([inpaint_telea(colour, grid, MIX_TELEA_RADIUS), colour_propagation(colour, grid, level=MIX_LEVEL,
                                                                                         sweeps=0)]).astype(np.float32)
