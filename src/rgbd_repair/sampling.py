"""Down- and up-sampling on one pixel grid.

Convention (the super-resolution protocol of the SPEC): low-resolution pixel ``(i, j)`` sits at
full-resolution pixel ``(i * s, j * s)``; nearest down-sampling is ``a[::s, ::s]``. The
bilinear and bicubic down-samplers low-pass with their kernel (stretched by ``s``) and sample
on that same grid, so a network or baseline sees the same geometry whichever sampler made
its input. Up-sampling interpolates at the true positions ``x / s``. Missing depth (0) never
leaks into a valid pixel: filtering is normalised by the valid weight.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["DOWNSAMPLERS", "downsample", "upsample", "upsample_torch"]

DOWNSAMPLERS = ("nearest", "bilinear", "bicubic")


def _kernel(scale: int, method: str) -> np.ndarray:
    if method == "bilinear":
        t = np.arange(-scale + 1, scale) / scale
        k = 1.0 - np.abs(t)
    elif method == "bicubic":  # Keys, a = -0.5
        t = np.abs(np.arange(-2 * scale + 1, 2 * scale) / scale)
        a = -0.5
        k = np.where(t <= 1, (a + 2) * t**3 - (a + 3) * t**2 + 1,
                     np.where(t < 2, a * t**3 - 5 * a * t**2 + 8 * a * t - 4 * a, 0.0))
    else:
        raise ValueError(f"unknown down-sampler {method!r}; use one of {DOWNSAMPLERS}")
    return (k / k.sum()).astype(np.float64)


def _out_size(n: int, scale: int) -> int:
    return (n + scale - 1) // scale


def downsample(a: np.ndarray, scale: int, method: str = "nearest", depth: bool = False) -> np.ndarray:
    """Down-sample an HxW or HxWxC array by an integer ``scale`` onto the ``[::scale]`` grid.

    ``depth=True`` treats 0 as missing: the filter is normalised by the valid weight and a low
    pixel whose window holds no valid value stays 0.
    """
    if scale == 1:
        return a.copy()
    if method == "nearest":
        return np.ascontiguousarray(a[::scale, ::scale])
    k = _kernel(scale, method)
    src = a.astype(np.float64)
    if depth:
        valid = (src > 0).astype(np.float64)
        num = cv2.sepFilter2D(src * valid, -1, k, k, borderType=cv2.BORDER_REFLECT)
        den = cv2.sepFilter2D(valid, -1, k, k, borderType=cv2.BORDER_REFLECT)
        out = np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)
        out = np.where((src > 0) | (den > 0.5), out, 0.0)  # mostly-missing windows stay missing
        out = np.maximum(out, 0.0)
    else:
        out = cv2.sepFilter2D(src, -1, k, k, borderType=cv2.BORDER_REFLECT)
    out = out[::scale, ::scale]
    if a.dtype == np.uint8:
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return out.astype(a.dtype)


def upsample_torch(x: torch.Tensor, scale: int, mode: str = "bilinear") -> torch.Tensor:
    """(B, C, h, w) -> (B, C, h*s, w*s), interpolating at low-resolution coordinate ``x / s``.

    The last low-resolution row and column are extended by replication (the full-resolution
    pixels past ``(h - 1) * s`` have no right neighbour).
    """
    if scale == 1:
        return x
    h, w = x.shape[-2:]
    if mode == "nearest":
        idx_y = torch.clamp(torch.div(torch.arange(h * scale, device=x.device) + scale // 2, scale, rounding_mode="floor"), max=h - 1)
        idx_x = torch.clamp(torch.div(torch.arange(w * scale, device=x.device) + scale // 2, scale, rounding_mode="floor"), max=w - 1)
        return x[:, :, idx_y][:, :, :, idx_x]
    ext = 1 if mode == "bilinear" else 2
    xp = F.pad(x, (0, ext, 0, ext), mode="replicate")
    if mode == "bicubic":
        xp = F.pad(xp, (1, 0, 1, 0), mode="replicate")
        full = F.interpolate(xp, size=((h + 2) * scale + 1, (w + 2) * scale + 1), mode="bicubic", align_corners=True)
        return full[:, :, scale : scale + h * scale, scale : scale + w * scale]
    full = F.interpolate(xp, size=(h * scale + 1, w * scale + 1), mode=mode, align_corners=True)
    return full[:, :, : h * scale, : w * scale]


def upsample(a: np.ndarray, scale: int, mode: str = "bilinear") -> np.ndarray:
    """NumPy form of :func:`upsample_torch` for HxW or HxWxC arrays (float result)."""
    t = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
    t = t[None, None] if t.ndim == 2 else t.permute(2, 0, 1)[None]
    out = upsample_torch(t, scale, mode)[0]
    return (out[0] if a.ndim == 2 else out.permute(1, 2, 0)).numpy()
