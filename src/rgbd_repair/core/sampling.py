"""Down- and up-sampling by an integer factor on an explicit pixel grid.

Two conventions for where low-resolution pixel ``i`` sits on the full-resolution grid
(``GRIDS``):

* ``center`` (the default of the tool): pixel ``i`` covers full-resolution pixels
  ``s*i .. s*i+s-1`` and sits at their centre, ``s*i + (s-1)/2``. This is what a real
  low-resolution sensor registered to a colour camera delivers, what any image resize makes
  (OpenCV, PIL, ``F.interpolate(align_corners=False)``) and the protocol of the guided depth
  super-resolution literature (bicubic down-sampling of the reference cropped to a multiple
  of ``s``; ``h // s`` rows).
* ``corner`` ("every s-th pixel"): pixel ``i`` sits on full-resolution pixel ``s*i``; nearest
  down-sampling is ``a[::s, ::s]`` (``ceil(h / s)`` rows).

Every resampling is one separable linear map, ``R_y @ a @ R_x^T``, with the rows of ``R``
built the way PIL builds them: the kernel (nearest, bilinear, or Keys bicubic with a = -0.5)
is stretched by ``s`` when down-sampling (anti-aliasing), evaluated at the true positions,
truncated at the frame border and renormalised. On the ``center`` grid this reproduces PIL's
``Image.resize`` (tested), so our literature-protocol numbers are comparable with published
ones. Missing depth (0) never leaks into a valid pixel: ``depth=True`` normalises by the
valid weight.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch
import torch.nn.functional as F

from .errors import RgbdError

DOWNSAMPLERS = ("nearest", "bilinear", "bicubic")


GRIDS = ("center", "corner")


def check_grid(grid: str) -> str:
    if grid not in GRIDS:

        raise RgbdError(f"unknown pixel grid {grid!r}; use 'center' (a resized or real low-resolution image) "
                        "or 'corner' (every s-th pixel)")
    return grid


def lr_size(n: int, scale: int, grid: str) -> int:
    """Low-resolution length of a full-resolution length ``n``."""
    return (n + scale - 1) // scale if grid == "corner" else max(n // scale, 1)


def _kernel(t: np.ndarray, method: str) -> np.ndarray:
    t = np.abs(t)
    if method == "bilinear":
        return np.maximum(1.0 - t, 0.0)
    if method == "bicubic":  # Keys, a = -0.5 (PIL, MATLAB)
        a = -0.5
        return np.where(t <= 1, (a + 2) * t**3 - (a + 3) * t**2 + 1,
                        np.where(t < 2, a * t**3 - 5 * a * t**2 + 8 * a * t - 4 * a, 0.0))
    raise ValueError(f"unknown resampling method {method!r}; use one of {DOWNSAMPLERS}")


@lru_cache(maxsize=256)
def _matrix(n_in: int, n_out: int, factor: float, method: str, grid: str) -> np.ndarray:
    i = np.arange(n_out, dtype=np.float64)
    if grid == "corner":
        pos = i * factor
    else:
        pos = (i + 0.5) * factor - 0.5
    m = np.zeros((n_out, n_in), np.float64)
    if method == "nearest":
        j = np.clip(np.floor(pos + 0.5), 0, n_in - 1).astype(int)
        m[np.arange(n_out), j] = 1.0
        return m
    stretch = max(factor, 1.0)
    support = (1.0 if method == "bilinear" else 2.0) * stretch
    j = np.arange(n_in, dtype=np.float64)
    d = j[None, :] - pos[:, None]
    m = np.where(np.abs(d) < support, _kernel(d / stretch, method), 0.0)
    s = m.sum(1, keepdims=True)
    bad = np.abs(s[:, 0]) < 1e-12
    if bad.any():  # a position outside the frame: its nearest pixel
        m[bad] = 0.0
        m[np.flatnonzero(bad), np.clip(np.rint(pos[bad]), 0, n_in - 1).astype(int)] = 1.0
        s = m.sum(1, keepdims=True)
    return m / s


def _apply(a: np.ndarray, ry: np.ndarray, rx: np.ndarray) -> np.ndarray:
    """``ry @ a @ rx.T`` over the first two axes of an HxW or HxWxC array (float64). Computed
    with PyTorch, not NumPy: NumPy's BLAS keeps its own threads spinning after a product, and
    they took the cores from the network that runs next (the realtime completion ran at 47
    instead of 22 ms a frame)."""
    t = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))
    my, mx = torch.from_numpy(ry), torch.from_numpy(rx)
    if t.ndim == 2:
        return (my @ t @ mx.T).numpy()
    return torch.einsum("ih,hwc,jw->ijc", my, t, mx).numpy()


def downsample(a: np.ndarray, scale: int, method: str = "nearest", depth: bool = False,
               grid: str = "corner") -> np.ndarray:
    """Down-sample an HxW or HxWxC array by an integer ``scale`` onto ``grid``.

    ``depth=True`` treats 0 as missing: the filter is normalised by the valid weight and a low
    pixel whose window is mostly missing stays 0. uint8 input gives rounded uint8.
    """
    check_grid(grid)
    if scale == 1:
        return a.copy()
    H, W = a.shape[:2]
    h, w = lr_size(H, scale, grid), lr_size(W, scale, grid)
    ry, rx = _matrix(H, h, float(scale), method, grid), _matrix(W, w, float(scale), method, grid)
    if method == "nearest":
        iy, ix = ry.argmax(1), rx.argmax(1)
        return np.ascontiguousarray(a[iy][:, ix])
    if depth:
        valid = (a > 0).astype(np.float64)
        num = _apply(np.where(a > 0, a, 0), ry, rx)
        den = _apply(valid, ry, rx)
        out = np.where(den > 0.5, num / np.maximum(den, 1e-6), 0.0)  # mostly-missing windows stay missing
        out = np.maximum(out, 0.0)
    else:
        out = _apply(a, ry, rx)
    if a.dtype == np.uint8:
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return out.astype(a.dtype)


def upsample_torch(x: torch.Tensor, scale: int, mode: str = "bilinear", grid: str = "corner") -> torch.Tensor:
    """(B, C, h, w) -> (B, C, h*s, w*s), interpolated at the true positions of ``grid``.

    Nearest and bilinear are written with ``F.interpolate`` (so that an exported graph keeps
    dynamic sizes; the values equal the matrix form's, tested); bicubic uses the matrices, since
    PyTorch's bicubic kernel (a = -0.75) is not PIL's."""
    check_grid(grid)
    if scale == 1:
        return x
    h, w = x.shape[-2:]
    if mode == "nearest" and grid == "center":
        return F.interpolate(x, scale_factor=float(scale), mode="nearest")
    if mode == "bilinear" and grid == "center":
        return F.interpolate(x, scale_factor=float(scale), mode="bilinear", align_corners=False)
    if mode == "nearest":  # corner: sample round(Y / s)
        iy = torch.clamp(torch.div(torch.arange(h * scale, device=x.device) + scale // 2, scale, rounding_mode="floor"), max=h - 1)
        ix = torch.clamp(torch.div(torch.arange(w * scale, device=x.device) + scale // 2, scale, rounding_mode="floor"), max=w - 1)
        return x[:, :, iy][:, :, :, ix]
    if mode == "bilinear":  # corner: the last row and column extend by replication
        xp = F.pad(x, (0, 1, 0, 1), mode="replicate")
        full = F.interpolate(xp, size=(h * scale + 1, w * scale + 1), mode="bilinear", align_corners=True)
        return full[:, :, : h * scale, : w * scale]
    ry = torch.from_numpy(_matrix(h, h * scale, 1.0 / scale, mode, grid)).to(x.dtype)
    rx = torch.from_numpy(_matrix(w, w * scale, 1.0 / scale, mode, grid)).to(x.dtype)
    return torch.matmul(torch.matmul(ry, x), rx.T)


JBU_MIN_WEIGHT = 1e-12  # total weight under which joint bilateral upsampling takes the nearest sample


JBU_TAPS = 16  # samples joint bilateral upsampling averages at its default radius 2: (2 radius)^2


def _jbu_taps(depth: torch.Tensor, rgb: torch.Tensor, scale: int, grid: str, radius: int, sigma_space: float,
              sigma_range: float):
    """The taps of :func:`joint_bilateral_upsample_torch`, one at a time: ``(sample value,
    weight)``, each (B, 1, h*s, w*s), for ``d = (dy, dx)`` in row-major order (missing samples
    weigh 0)."""
    check_grid(grid)
    h, w = depth.shape[-2:]
    H, W = h * scale, w * scale
    if rgb.shape[-2] < H or rgb.shape[-1] < W:
        raise ValueError(f"colour {tuple(rgb.shape[-2:])} is smaller than the output {(H, W)}; "
                         "give the high-resolution colour of the frame")
    dl = depth.float()
    rgb = rgb[..., :H, :W].float()
    lo, hi = radius - 1, radius  # taps d = -lo .. hi

    def floor_up(x: torch.Tensor) -> torch.Tensor:  # value of sample floor(Y/s), padded for the shifts
        up = x.repeat_interleave(scale, dim=2).repeat_interleave(scale, dim=3)
        return F.pad(up, (lo * scale, hi * scale, lo * scale, hi * scale), mode="replicate")

    dq_all = floor_up(dl)
    off = scale // 2 if grid == "center" else 0
    cq_all = floor_up(rgb[:, :, off::scale, off::scale][:, :, :h, :w].contiguous()) * (1.0 / (math.sqrt(2.0) * sigma_range))
    g = rgb * (1.0 / (math.sqrt(2.0) * sigma_range))

    def space(n: int, d: int) -> torch.Tensor:  # exp(-|q - y|^2 / 2 sigma^2), q clamped
        Y = torch.arange(n * scale, dtype=torch.float32, device=depth.device)
        pos = (Y + 0.5) / scale - 0.5 if grid == "center" else Y / scale
        q = (torch.floor(Y / scale) + d).clamp(0, n - 1)
        return torch.exp(-((q - pos) ** 2) / (2 * sigma_space**2))

    for dy in range(-lo, hi + 1):
        wy = space(h, dy).view(1, 1, H, 1)
        ys = slice((dy + lo) * scale, (dy + lo) * scale + H)
        for dx in range(-lo, hi + 1):
            wx = space(w, dx).view(1, 1, 1, W)
            xs = slice((dx + lo) * scale, (dx + lo) * scale + W)
            dq = dq_all[:, :, ys, xs]
            wgt = (cq_all[:, :, ys, xs] - g).square_().sum(1, keepdim=True).clamp_max_(60.0).neg_().exp_()
            yield dq, wgt.mul_(wy * wx).mul_(dq > 0)


def joint_bilateral_upsample_torch(depth: torch.Tensor, rgb: torch.Tensor, scale: int, grid: str = "corner",
                                   radius: int = 2, sigma_space: float = 0.5, sigma_range: float = 50.0) -> torch.Tensor:
    """Joint bilateral upsampling (Kopf et al. 2007) of depth (B, 1, h, w) in metres, 0 =
    missing, guided by colour (B, 3, >= h*s, >= w*s) on 0..255 -> (B, 1, h*s, w*s).

    Each output pixel ``Y`` averages the low-resolution samples ``q = floor(Y / s) + d`` for
    ``d`` in ``-radius+1 .. radius`` (per axis, clamped to the frame), weighted by
    ``exp(-|q - y|^2 / (2 sigma_space^2))`` with ``y`` the pixel's low-resolution coordinate on
    ``grid`` (``Y/s`` on the corner grid, ``(Y+.5)/s - .5`` on the center grid) and by
    ``exp(-||I(Y) - I(p_q)||^2 / (2 sigma_range^2))``, the high-resolution colour difference
    between the pixel and the sample's position ``p_q`` (``q*s``; on the center grid the block's
    middle pixel ``q*s + s//2``). Missing samples get weight 0; a pixel without any falls back
    to its nearest sample. The defaults were tuned on NYU-v2 train frames at x4 (sigma_space 0.5,
    sigma_range 50: 4.84 cm against bilinear's 5.85 cm; sigma_space 1 and 2 were worse than
    bilinear).

    Computed with shifted slices rather than gathers: the sample ``floor(Y/s) + d`` of every
    pixel is the nearest-floor up-sampled frame shifted by ``d * s`` pixels (edge-replicated), so
    each tap is a handful of whole-frame operations (measured at 640x480 output, 2 threads: 26 ms at
    x2 and 22 ms at x4, against 78 and 83 ms for indexed gathers; the outputs agree within 2e-6 m)."""
    num = den = None
    for dq, wgt in _jbu_taps(depth, rgb, scale, grid, radius, sigma_space, sigma_range):
        num = wgt * dq if num is None else num.addcmul_(wgt, dq)
        den = wgt.clone() if den is None else den.add_(wgt)
    ok = den > JBU_MIN_WEIGHT
    return torch.where(ok, num / den.clamp_min(JBU_MIN_WEIGHT), upsample_torch(depth.float(), scale, "nearest", grid))


def joint_bilateral_taps(depth: torch.Tensor, rgb: torch.Tensor, scale: int, grid: str = "corner",
                         radius: int = 2, sigma_space: float = 0.5, sigma_range: float = 50.0,
                         floor: float = 1e-8, out: tuple[torch.Tensor, torch.Tensor] | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """The samples and normalised weights that :func:`joint_bilateral_upsample_torch` averages:
    ``(values, weights)``, each (B, (2 radius)^2, h*s, w*s), values in the depth's units and
    weights summing to 1 over the taps, so that ``(values * weights).sum(1)`` is the joint
    bilateral upsampling. Weights below ``floor`` are set to 0 (products of such weights with
    other small factors would be denormal floats, slow on x86); a pixel whose total weight is
    below the up-sampling's threshold (where it falls back to the nearest sample) gets all-zero
    weights. ``out``: two tensors of those shapes (views into a larger input, say) to write into."""
    n = (2 * radius) ** 2
    v, wt = out if out is not None else (None, None)
    for i, (dq, wgt) in enumerate(_jbu_taps(depth, rgb, scale, grid, radius, sigma_space, sigma_range)):
        if v is None:  # written in place: stacking the taps' copies cost twice as long
            v, wt = dq.new_empty(dq.shape[0], n, *dq.shape[2:]), wgt.new_empty(wgt.shape[0], n, *wgt.shape[2:])
        v[:, i : i + 1], wt[:, i : i + 1] = dq, wgt
    den = wt.sum(1, keepdim=True)
    wt.mul_(torch.where(den > JBU_MIN_WEIGHT, den.clamp_min(JBU_MIN_WEIGHT).reciprocal(), torch.zeros_like(den)))
    return v, wt.mul_(wt >= floor)


def upsample(a: np.ndarray, scale: int, mode: str = "bilinear", grid: str = "corner") -> np.ndarray:
    """NumPy form of :func:`upsample_torch` for HxW or HxWxC arrays (float32 result)."""
    check_grid(grid)
    if scale == 1:
        return a.astype(np.float32)
    h, w = a.shape[:2]
    ry = _matrix(h, h * scale, 1.0 / scale, mode, grid)
    rx = _matrix(w, w * scale, 1.0 / scale, mode, grid)
    if mode == "nearest":
        return np.ascontiguousarray(a[ry.argmax(1)][:, rx.argmax(1)]).astype(np.float32)
    return _apply(a, ry, rx).astype(np.float32)


def regrid(lr: np.ndarray, scale: int, src: str, dst: str) -> np.ndarray:
    """Resample a low-resolution HxW depth from grid ``src`` to grid ``dst`` (same size): the
    samples move by ``(s-1)/(2s)`` low-resolution pixels, interpolated bicubically (clamped to
    the input's range so that no overshoot appears at edges). Missing pixels must be filled first."""
    check_grid(src), check_grid(dst)
    if src == dst or scale == 1:
        return lr.copy()
    h, w = lr.shape
    shift = (scale - 1) / (2.0 * scale) * (1 if src == "center" else -1)  # corner pos in center coords: -shift
    def mat(n: int) -> np.ndarray:
        pos = np.arange(n) - shift
        d = np.arange(n)[None, :] - pos[:, None]
        m = np.where(np.abs(d) < 2, _kernel(d, "bicubic"), 0.0)
        return m / m.sum(1, keepdims=True)
    out = _apply(lr, mat(h), mat(w))
    return np.clip(out, lr.min(), lr.max()).astype(lr.dtype)
