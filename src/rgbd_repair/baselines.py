"""Classical baselines with the same interface as ours.

Completion: ``fn(rgb uint8 HxWx3, depth float32 metres with 0 = missing) -> depth`` (every
pixel filled). Super-resolution: ``fn(rgb_hr, depth_lr, scale, grid="corner") -> depth_hr`` on a pixel grid
of :mod:`rgbd_repair.sampling`.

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
import torch.nn.functional as F

from .sampling import joint_bilateral_upsample_torch, upsample

__all__ = ["COMPLETION_BASELINES", "SR_BASELINES", "nearest_fill", "nearest_fill_distance", "push_pull", "inpaint_telea", "inpaint_ns",
           "ip_basic_fill", "colorization_fill", "colour_propagation", "initial_fill", "realsense_fill", "joint_bilateral_upsample", "sr_base",
           "guided_filter_upsample"]


# ----------------------------------------------------------------------------- completion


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


def inpaint_telea(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """OpenCV's fast-marching inpainting (Telea 2004) on 16-bit millimetres."""
    return _inpaint(depth, cv2.INPAINT_TELEA)


# a network's propagation channel: the level of colour_propagation it is solved on exactly (of
# the grid the network reads), by the fill's name (docs/METHOD.md, departure 29; the finer one
# measured on the fold networks and not shipped: docs/HISTORY.md, "one level finer")
GUIDE_LEVELS = {"nearest+propagation": 2, "nearest+fine_propagation": 1}
FILLS = ("telea", "nearest", *GUIDE_LEVELS)  # the fills a completion network can correct
GRAY = np.array([0.299, 0.587, 0.114], np.float32)  # RGB -> gray, as OpenCV weighs it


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


def _neighbours(t: torch.Tensor) -> torch.Tensor:
    """(B,1,H,W) -> (B,9,H,W): each pixel's 3x3 neighbourhood in raster order (4: itself),
    replicate-padded."""
    b, _, h, w = t.shape
    return F.unfold(F.pad(t, (1, 1, 1, 1), mode="replicate"), 3).view(b, 9, h, w)


def affinities(gray: torch.Tensor) -> torch.Tensor:
    """(B,1,H,W) gray 0..1 -> (B,9,H,W): the colorization fill's weights of each pixel's 8
    neighbours (Levin et al. 2004, as the NYU toolbox sets them): ``exp(-(g_i - g_j)^2 / s_i)``
    with ``s_i`` 0.6 times the variance of the 3x3 window (at least 2e-6, and at least the
    smallest squared difference in the window over ln 100), 0 across the frame's edge and at
    the centre, each pixel's weights summing to 1. The exponent stops at 30 (a weight of 1e-13,
    no float32 denormals), so that every pixel is tied to its neighbours."""
    b, _, h, w = gray.shape
    nb = _neighbours(gray)
    inside = F.unfold(F.pad(torch.ones(1, 1, h, w, dtype=gray.dtype), (1, 1, 1, 1)), 3).view(1, 9, h, w).clone()
    inside[:, 4] = 0
    d2 = (nb - gray) ** 2
    cnt = inside.sum(1, keepdim=True) + 1
    mean = ((nb * inside).sum(1, keepdim=True) + gray) / cnt
    var = ((((nb - mean) ** 2) * inside).sum(1, keepdim=True) + (gray - mean) ** 2) / cnt
    floor = torch.where(inside > 0, d2, torch.full_like(d2, 1e9)).amin(1, keepdim=True) / np.log(100.0)
    s = torch.maximum((0.6 * var).clamp_min(2e-6), floor)
    wt = torch.exp(-(d2 / s).clamp(max=30.0)) * inside
    return wt / wt.sum(1, keepdim=True)


def _solve_harmonic(weights: torch.Tensor, depth: torch.Tensor, fixed: torch.Tensor) -> torch.Tensor:
    """The exact solution of ``x_i = sum_j w_ij x_j`` where not ``fixed``, ``x = depth`` where
    ``fixed``, on one (1,1,h,w) grid: one sparse LU solve (SciPy) over the free pixels only."""
    _, _, h, w = depth.shape
    n = h * w
    cols = _neighbours(torch.arange(n, dtype=torch.float64).view(1, 1, h, w)).view(9, n).numpy().astype(np.int64)
    wn, fx = weights.view(9, n).double().numpy(), fixed.view(n).numpy()
    x = depth.view(n).double().numpy().copy()
    free = np.flatnonzero(~fx)
    if not free.size:  # every cell holds a measured pixel
        return depth.clone()
    at = np.full(n, -1)
    at[free] = np.arange(free.size)
    c, wf = cols[:, free], wn[:, free]
    rhs = (wf * np.where(fx[c], x[c], 0.0)).sum(0)  # the held neighbours' share
    keep = (wf > 0) & ~fx[c]
    rows = np.broadcast_to(np.arange(free.size), (9, free.size))
    A = sp.csc_matrix((-wf[keep], (rows[keep], at[c][keep])), shape=(free.size, free.size)) + sp.identity(free.size, format="csc")
    x[free] = spla.spsolve(A, rhs)
    return torch.from_numpy(x.astype(np.float32)).view(1, 1, h, w)


def colour_propagation(rgb: np.ndarray, depth: np.ndarray, level: int = 2, sweeps: int = 10) -> np.ndarray:
    """A fast form of the colorization fill (:func:`colorization_fill`, Levin et al. 2004):
    the holes take the depth that makes each missing pixel the :func:`affinities`-weighted mean
    of its 8 neighbours, measured pixels held. Solved coarse to fine: gray and depth averaged
    (depth over its measured pixels) down ``level`` halvings, the system solved exactly there
    (a cell is measured where any of its pixels is), then at each finer level the solution
    interpolated bilinearly and ``sweeps`` Jacobi sweeps of that level's system. ``rgb`` HxWx3
    on 0..255, any dtype. On the 31 validation frames it was tuned on (every 4th): level 2 with
    10 sweeps 0.739x Telea in about 130 ms a 640x480 frame, level 1 0.719x in 260 ms, against
    the toolbox fill's 0.712x in 5.6 s (docs/METHOD.md). Measured pixels are returned unchanged."""
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    with torch.inference_mode():
        d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None, None]
        m = (d > 0).float()
        g = torch.from_numpy(np.ascontiguousarray(rgb, dtype=np.float32) @ GRAY / 255.0)[None, None]
        pyramid = [(g, d * m, m)]
        for _ in range(level):
            pyramid.append(tuple(F.avg_pool2d(t, 2, ceil_mode=True) for t in pyramid[-1]))
        x = None
        for lvl in reversed(range(level + 1)):
            gray, num, cover = pyramid[lvl]
            fixed = cover > 0
            dl = num / cover.clamp_min(1e-12)
            if x is None:
                x = _solve_harmonic(affinities(gray), dl, fixed)
                continue
            x = torch.where(fixed, dl, F.interpolate(x, size=gray.shape[-2:], mode="bilinear", align_corners=False))
            if sweeps:
                wt = affinities(gray)
                for _ in range(sweeps):
                    x = torch.where(fixed, dl, (wt * _neighbours(x)).sum(1, keepdim=True))
        out = x[0, 0].numpy()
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
    from .models import push_pull_fill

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


# ----------------------------------------------------------------------------- super-resolution


def _interp(mode: str):
    def fn(rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int, grid: str = "corner") -> np.ndarray:
        return np.maximum(upsample(depth_lr, scale, mode, grid), 0).astype(np.float32)

    fn.__doc__ = f"{mode} interpolation at the true sample positions"
    return fn


def joint_bilateral_upsample(rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int, grid: str = "corner",
                             radius: int = 2, sigma_space: float = 0.5, sigma_range: float = 50.0) -> np.ndarray:
    """Joint bilateral upsampling (Kopf et al. 2007) with the baselines' interface: the NumPy
    form of :func:`rgbd_repair.sampling.joint_bilateral_upsample_torch` (its docstring gives
    the weights and the tuning)."""
    dl = torch.from_numpy(np.ascontiguousarray(depth_lr, dtype=np.float32))[None, None]
    rgb = torch.from_numpy(np.ascontiguousarray(rgb_hr, dtype=np.float32)).permute(2, 0, 1)[None]
    out = joint_bilateral_upsample_torch(dl, rgb, scale, grid, radius, sigma_space, sigma_range)
    return out[0, 0].numpy().astype(np.float32)


def _box(a: np.ndarray, r: int) -> np.ndarray:
    return cv2.boxFilter(a, -1, (2 * r + 1, 2 * r + 1), normalize=True, borderType=cv2.BORDER_REFLECT)


def guided_filter_upsample(rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int, grid: str = "corner",
                           radius: int | None = None, eps: float = 1e-3) -> np.ndarray:
    """Guided-filter upsampling (He et al. 2010): bilinear up-sampling filtered by the guided
    filter with the high-resolution gray image as guide (radius ``scale`` by default; tuned on
    NYU-v2 train frames, where every setting tried stayed worse than bilinear on depth)."""
    r = scale if radius is None else radius
    p = upsample(depth_lr, scale, "bilinear", grid).astype(np.float64)
    H, W = p.shape
    I = cv2.cvtColor(rgb_hr[:H, :W], cv2.COLOR_RGB2GRAY).astype(np.float64) / 255.0
    mI, mp = _box(I, r), _box(p, r)
    cov = _box(I * p, r) - mI * mp
    var = _box(I * I, r) - mI * mI
    a = cov / (var + eps)
    b = mp - a * mI
    return np.maximum(_box(a, r) * I + _box(b, r), 0).astype(np.float32)


def sr_base(rgb_lr: np.ndarray, depth_lr: np.ndarray, scale: int, rgb_hr: np.ndarray | None = None) -> np.ndarray:
    """The estimate the super-resolution network corrects, HxWx4 (colour 0..255, depth metres).
    With the full-resolution colour ``rgb_hr`` known (guided up-sampling): that colour, and depth
    by joint bilateral upsampling guided by it. Without: both interpolated bilinearly."""
    if rgb_hr is not None:
        H, W = depth_lr.shape[0] * scale, depth_lr.shape[1] * scale
        colour = rgb_hr[:H, :W].astype(np.float32)
        depth = joint_bilateral_upsample(rgb_hr, depth_lr, scale)
    else:
        colour = upsample(rgb_lr.astype(np.float32), scale, "bilinear")
        depth = np.maximum(upsample(depth_lr, scale, "bilinear"), 0)
    return np.concatenate([colour, depth[:, :, None]], 2).astype(np.float32)


SR_BASELINES = {
    "nearest": _interp("nearest"),
    "bilinear": _interp("bilinear"),
    "bicubic": _interp("bicubic"),
    "joint_bilateral": joint_bilateral_upsample,
    "guided_filter": guided_filter_upsample,
}
