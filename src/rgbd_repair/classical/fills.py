"""Classical baselines with the same interface as ours.

Completion: ``fn(rgb uint8 HxWx3, depth float32 metres with 0 = missing) -> depth`` (every
pixel filled). Super-resolution: ``fn(rgb_hr, depth_lr, scale, grid="corner") -> depth_hr`` on a pixel grid
of :mod:`rgbd_repair.core.sampling`.

Completion: nearest valid pixel; OpenCV inpainting (Telea, Navier-Stokes) on 16-bit
millimetres (OpenCV's float path misbehaves on depth); an IP-Basic-style morphological fill
(Ku et al. 2018); the NYU toolbox's colorization fill (Levin et al., a sparse linear solve
guided by the colour image) and its fast coarse-to-fine form (:func:`colour_propagation`); the
RealSense SDK's hole-filling modes.
Super-resolution: nearest, bilinear, bicubic, joint bilateral upsampling (Kopf et al. 2007),
guided-filter upsampling (He et al. 2010).
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from .propagation import colour_propagation
from .pushpull import push_pull_fill


def nearest_fill(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Each missing pixel takes the value of the nearest valid pixel (Euclidean)."""
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    _, (iy, ix) = ndi.distance_transform_edt(~valid, return_indices=True)
    return depth[iy, ix].astype(np.float32)


def nearest_fill_distance(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(fill, distance)``: each missing pixel takes the value of a nearest valid pixel, and
    each pixel's distance in pixels to it (0 where measured; both 0 where nothing is), by
    OpenCV's 5x5 chamfer distance transform with labels: within 2 % of the Euclidean distance
    and 4-6x faster than :func:`nearest_fill`'s exact transform (about 8 against 40 ms at
    640x480), for the error head that runs on every frame."""
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy(), np.zeros(depth.shape, np.float32)
    dist, labels = cv2.distanceTransformWithLabels((~valid).astype(np.uint8), cv2.DIST_L2, 5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    values = np.zeros(int(valid.sum()) + 1, np.float32)
    values[1:] = depth[valid]  # labels number the valid pixels in raster order from 1
    return values[labels], dist.astype(np.float32)


def _inpaint(depth: np.ndarray, flag: int, radius: int = 5) -> np.ndarray:
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    mm = np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)
    out = cv2.inpaint(mm, (~valid).astype(np.uint8), radius, flag).astype(np.float32) / 1000.0
    return np.where(valid, depth, out).astype(np.float32)


def inpaint_telea(rgb: np.ndarray, depth: np.ndarray, radius: int = 5) -> np.ndarray:
    """OpenCV's fast-marching inpainting (Telea 2004) on 16-bit millimetres, each pixel from the
    known pixels within ``radius``."""
    return _inpaint(depth, cv2.INPAINT_TELEA, radius)


# a network's propagation channel: the level of colour_propagation it is solved on exactly (of
# the grid the network reads), by the fill's name (docs/METHOD.md, departure 29; the finer one
# measured on the fold networks and not shipped: docs/HISTORY.md, "one level finer")
GUIDE_LEVELS = {"nearest+propagation": 2, "nearest+fine_propagation": 1}


FILLS = ("telea", "nearest", *GUIDE_LEVELS)  # the fills a completion network can correct


def initial_fill(depth: np.ndarray, method: str = "telea", rgb: np.ndarray | None = None) -> np.ndarray:
    """The fill that a completion network corrects: OpenCV Telea for ``CompletionNet(residual=True)``
    (the ``paper`` set), the nearest valid pixel (``method="nearest"``) for ``GuidedCompletion``,
    whose cost does not grow with the holes. ``"nearest+propagation"`` (colour ``rgb`` needed):
    H x W x 2, the nearest fill (the one corrected) and the colour-affinity propagation solved
    on every 4th pixel of the grid given and interpolated back (:func:`colour_propagation` at
    level 2, no finer sweeps: about 6 ms on the 320x240 grid of a step-2 network), which the
    network reads beside it; ``"nearest+fine_propagation"`` the same solved on every 2nd pixel
    (level 1: closer to the full-resolution propagation, 1.5-5x the time; no shipped file reads it)."""
    if method == "nearest":
        return nearest_fill(None, depth)
    if method in GUIDE_LEVELS:
        if rgb is None:
            raise ValueError("the propagation fill needs the colour image (rgb)")
        return np.stack([nearest_fill(None, depth), colour_propagation(rgb, depth, level=GUIDE_LEVELS[method], sweeps=0)], -1)
    if method != "telea":
        raise ValueError(f"unknown initial fill {method!r}; one of {FILLS}")
    return _inpaint(depth, cv2.INPAINT_TELEA)


def inpaint_ns(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """OpenCV's Navier-Stokes inpainting on 16-bit millimetres."""
    return _inpaint(depth, cv2.INPAINT_NS)


def _diamond(n: int) -> np.ndarray:
    r = n // 2
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return (np.abs(x) + np.abs(y) <= r).astype(np.uint8)


def ip_basic_fill(rgb: np.ndarray, depth: np.ndarray, max_depth: float = 10.0) -> np.ndarray:
    """IP-Basic-style morphological fill (Ku et al. 2018), adapted to dense indoor depth: invert
    (so dilation prefers near surfaces), dilate with a diamond, close, fill with growing
    kernels, median and Gaussian blur, invert back. Measured pixels are kept."""
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    inv = np.where(valid, max_depth + 0.1 - depth, 0).astype(np.float32)
    d = cv2.dilate(inv, _diamond(5))
    d = cv2.morphologyEx(d, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    for k in (7, 15, 31, 61):
        empty = d < 0.05
        if not empty.any():
            break
        d[empty] = cv2.dilate(d, np.ones((k, k), np.uint8))[empty]
    if (d < 0.05).any():  # anything still empty: nearest
        d = nearest_fill(rgb, np.where(d < 0.05, 0, d).astype(np.float32))
    d = cv2.medianBlur(d, 5)
    d = cv2.GaussianBlur(d, (5, 5), 0)
    out = np.where(d > 0.05, max_depth + 0.1 - d, 0).astype(np.float32)
    return np.where(valid, depth, out).astype(np.float32)


def colorization_fill(rgb: np.ndarray, depth: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """The NYU toolbox's ``fill_depth_colorization`` (Levin et al. 2004): neighbouring pixels of
    similar intensity get similar depth, solved as one sparse linear system (3x3 windows)."""
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    h, w = depth.shape
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64) / 255.0
    dmax = float(depth.max())
    d = depth.astype(np.float64) / dmax
    n = h * w
    idx = np.arange(n).reshape(h, w)
    offs = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]
    gp = np.pad(gray, 1, mode="edge")
    ip = np.pad(idx, 1, constant_values=-1)
    nb_g = np.stack([gp[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy, dx in offs])
    nb_i = np.stack([ip[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy, dx in offs])
    inside = nb_i >= 0
    cnt = inside.sum(0) + 1
    mean = (np.where(inside, nb_g, 0).sum(0) + gray) / cnt
    var = (np.where(inside, (nb_g - mean) ** 2, 0).sum(0) + (gray - mean) ** 2) / cnt
    c_var = np.maximum(var * 0.6, 2e-6)
    # the toolbox also floors the variance by the minimum squared difference in the window
    mgv = np.min(np.where(inside, (nb_g - gray) ** 2, np.inf), axis=0)
    c_var = np.maximum(c_var, -mgv / np.log(0.01))
    wts = np.where(inside, np.exp(-((nb_g - gray) ** 2) / c_var), 0.0)
    wts /= np.maximum(wts.sum(0), 1e-12)
    rows = np.broadcast_to(idx, nb_i.shape)[inside]
    cols = nb_i[inside]
    W = sp.csr_matrix((wts[inside], (rows, cols)), shape=(n, n))
    A = sp.identity(n, format="csr") - W
    g = valid.ravel().astype(np.float64) * alpha
    G = sp.diags(g)
    x = spla.spsolve((A + G).tocsc(), g * d.ravel())
    out = (x.reshape(h, w) * dmax).astype(np.float32)
    return np.where(valid, depth, np.maximum(out, 0)).astype(np.float32)


def realsense_fill(rgb: np.ndarray, depth: np.ndarray, mode: str = "farthest") -> np.ndarray:
    """The RealSense SDK hole-filling filter's modes: ``left`` (fill_from_left: each hole takes the
    nearest valid value to its left in the row), ``farthest`` / ``nearest`` (farest_from_around /
    nearest_from_around: repeatedly take the farthest / nearest valid 4-neighbour)."""
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    if mode == "left":
        h, w = depth.shape
        cols = np.where(valid, np.arange(w)[None, :], 0)
        last = np.maximum.accumulate(cols, axis=1)
        out = np.take_along_axis(depth, last, axis=1)
        # a row that starts with a hole has nothing on its left: take the first valid on its right
        still = out <= 0
        if still.any():
            out = np.where(still, nearest_fill(rgb, np.where(still, 0, out).astype(np.float32)), out)
        return out.astype(np.float32)
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    d = depth.astype(np.float32).copy()
    for _ in range(4 * max(depth.shape)):
        empty = d <= 0
        if not empty.any():
            break
        if mode == "farthest":
            nb = cv2.dilate(d, cross)
        elif mode == "nearest":
            nb = cv2.erode(np.where(empty, np.float32(1e9), d), cross)
            nb = np.where(nb >= 1e9, 0, nb)
        else:
            raise ValueError(f"unknown RealSense hole-filling mode {mode!r}")
        d = np.where(empty, nb, d)
    return d


def push_pull(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Pull-push pyramid fill (Gortler et al. 1996), the parameter-free fill under our network."""

    t = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None, None]
    with torch.inference_mode():
        return push_pull_fill(t, (t > 0).float())[0, 0].numpy()


COMPLETION_BASELINES = {
    "nearest": nearest_fill,
    "push_pull": push_pull,
    "opencv_telea": inpaint_telea,
    "opencv_ns": inpaint_ns,
    "ip_basic": ip_basic_fill,
    "colorization": colorization_fill,
    "propagation": colour_propagation,
    "realsense_left": lambda rgb, d: realsense_fill(rgb, d, "left"),
    "realsense_farthest": lambda rgb, d: realsense_fill(rgb, d, "farthest"),
    "realsense_nearest": lambda rgb, d: realsense_fill(rgb, d, "nearest"),
}
