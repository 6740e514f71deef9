"""Classical depth up-samplers: interpolation, joint bilateral, guided filter."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..core.sampling import joint_bilateral_upsample_torch, upsample


def _interp(mode: str):
    def fn(rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int, grid: str = "corner") -> np.ndarray:
        return np.maximum(upsample(depth_lr, scale, mode, grid), 0).astype(np.float32)

    fn.__doc__ = f"{mode} interpolation at the true sample positions"
    return fn


def joint_bilateral_upsample(rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int, grid: str = "corner",
                             radius: int = 2, sigma_space: float = 0.5, sigma_range: float = 50.0) -> np.ndarray:
    """Joint bilateral upsampling (Kopf et al. 2007) with the baselines' interface: the NumPy
    form of :func:`rgbd_repair.core.sampling.joint_bilateral_upsample_torch` (its docstring gives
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
