"""Colour-guided propagation: depth as the harmonic solution of colour affinities on a coarse grid."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch
import torch.nn.functional as F

GRAY = np.array([0.299, 0.587, 0.114], np.float32)  # RGB -> gray, as OpenCV weighs it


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
