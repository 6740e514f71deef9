"""A built-in example frame, rendered by the package itself (no download, no dataset).

:func:`render_room` ray-casts a small room seen by a Kinect-like camera: floor, walls and ceiling,
two boxes, a glossy ball, a window, and a dark cabinet. :func:`sensor_holes` then removes what
such a sensor loses: the window (glass, far outside), the ball's specular side, the black
cabinet front, projector shadows beside depth edges, and speckle at grazing angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.geometry import Intrinsics
from .holes import shadow_band_holes


@dataclass
class SyntheticFrame:
    rgb: np.ndarray        # uint8 HxWx3
    depth_true: np.ndarray  # float32 metres, dense
    depth_raw: np.ndarray   # float32 metres, with sensor-like holes (0)
    intrinsics: Intrinsics


def _rays(intr: Intrinsics, w: int, h: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1)


def render_room(width: int = 640, height: int = 480) -> tuple[np.ndarray, np.ndarray, np.ndarray, Intrinsics]:
    """Returns ``(rgb, depth_true, labels, intrinsics)``; labels: 0 wall/floor, 1 box, 2 ball,
    3 window, 4 dark cabinet. Depth is z along the optical axis in metres."""
    s = width / 640.0
    intr = Intrinsics(525.0 * s, 525.0 * s, (width - 1) / 2, (height - 1) / 2, width, height)
    d = _rays(intr, width, height)  # ray directions with z = 1, so t == depth z
    big = np.full((height, width), np.inf)
    t = big.copy()
    normal = np.zeros((height, width, 3))
    albedo = np.zeros((height, width, 3))
    label = np.zeros((height, width), np.int32)

    def hit(tt, n, col, lab):
        nonlocal t
        closer = (tt > 0) & (tt < t)
        t = np.where(closer, tt, t)
        normal[closer] = n if np.ndim(n) == 1 else n[closer]
        albedo[closer] = col if np.ndim(col) == 1 else col[closer]
        label[closer] = lab

    with np.errstate(divide="ignore", invalid="ignore"):
        # planes: floor y = 1.2, ceiling y = -1.5, back wall z = 4.6, side walls x = -2.3 / 2.5
        for axis, c, n, base in ((1, 1.2, (0, -1, 0), (0.55, 0.45, 0.35)), (1, -1.5, (0, 1, 0), (0.9, 0.9, 0.88)),
                                 (2, 4.6, (0, 0, -1), (0.75, 0.78, 0.7)), (0, -2.3, (1, 0, 0), (0.7, 0.65, 0.6)),
                                 (0, 2.5, (-1, 0, 0), (0.62, 0.7, 0.75))):
            tt = c / d[..., axis]
            p = d * tt[..., None]
            tex = np.asarray(base) * (0.85 + 0.15 * ((np.floor(p[..., (axis + 1) % 3] * 2.5) + np.floor(p[..., (axis + 2) % 3] * 2.5)) % 2))[..., None]
            hit(tt, np.asarray(n, float), tex, 0)
        # window on the back wall: seen through, nothing within range behind it
        p = d * (4.6 / d[..., 2])[..., None]
        win = (p[..., 0] > -0.3) & (p[..., 0] < 1.2) & (p[..., 1] > -1.1) & (p[..., 1] < -0.1) & (t >= 4.6 / d[..., 2] - 1e-6)
        albedo[win] = (0.8, 0.9, 1.0)
        label[win] = 3
        # boxes (axis-aligned, slab method)
        for lo, hi, col, lab in (((-1.6, 0.35, 2.3), (-0.6, 1.2, 3.1), (0.75, 0.3, 0.2), 1),
                                 ((0.5, 0.55, 1.7), (1.35, 1.2, 2.4), (0.2, 0.45, 0.75), 1),
                                 ((1.6, -0.2, 3.4), (2.5, 1.2, 4.3), (0.06, 0.06, 0.07), 4)):
            lo, hi = np.asarray(lo), np.asarray(hi)
            t1, t2 = lo / d, hi / d
            tn, tf = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
            ok = (tn < tf) & (tn > 0)
            face = np.argmax(np.minimum(t1, t2), -1)
            n = np.zeros_like(d)
            np.put_along_axis(n, face[..., None], -np.sign(np.take_along_axis(d, face[..., None], -1)), -1)
            hit(np.where(ok, tn, np.inf), n, np.asarray(col), lab)
        # glossy ball
        c, r = np.array([-0.1, 0.85, 2.5]), 0.35
        b = (d * c).sum(-1)
        dd = (d * d).sum(-1)
        disc = b * b - dd * ((c * c).sum() - r * r)
        tt = np.where(disc > 0, (b - np.sqrt(np.maximum(disc, 0))) / dd, np.inf)
        p = d * tt[..., None]
        n = (p - c) / r
        hit(tt, n, np.asarray((0.85, 0.8, 0.2)), 2)

    light = np.array([0.4, -0.8, -0.45])
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip((normal * light).sum(-1), 0, 1)
    view = -d / np.linalg.norm(d, axis=-1, keepdims=True)
    refl = 2 * (normal * light).sum(-1, keepdims=True) * normal - light
    spec = np.clip((refl * view).sum(-1), 0, 1) ** 40 * (label == 2)
    rgb = albedo * shade[..., None] + spec[..., None]
    rgb[label == 3] = (0.8, 0.9, 1.0)
    rgb = np.clip(rgb * 255, 0, 255).astype(np.uint8)
    depth = np.where(np.isfinite(t), t, 0).astype(np.float32)
    return rgb, depth, label, intr


def sensor_holes(rgb: np.ndarray, depth: np.ndarray, label: np.ndarray, seed: int = 0) -> np.ndarray:
    """The pixels a structured-light sensor would not measure in :func:`render_room`'s scene."""
    rng = np.random.default_rng(seed)
    holes = label == 3                                   # glass: nothing in range
    holes |= (label == 4) & (rng.random(depth.shape) < 0.97)  # black surface absorbs the pattern
    gray = rgb.astype(np.float32).mean(-1)
    holes |= (label == 2) & (gray > 215)                 # specular highlight on the ball
    holes |= shadow_band_holes(depth, rng, width=int(9 * depth.shape[1] / 640) + 1)
    gy, gx = np.gradient(depth)
    grazing = np.hypot(gx, gy) > 0.04 * np.maximum(depth, 1e-3)
    holes |= grazing & (rng.random(depth.shape) < 0.5)
    return holes


def demo_frame(width: int = 640, height: int = 480, seed: int = 0) -> SyntheticFrame:
    """The built-in example: a rendered room and its sensor-like raw depth."""
    rgb, depth, label, intr = render_room(width, height)
    holes = sensor_holes(rgb, depth, label, seed)
    raw = np.where(holes, 0.0, depth).astype(np.float32)
    # quantise the measured depth to millimetres as a 16-bit sensor would
    raw = np.round(raw * 1000.0) / 1000.0
    return SyntheticFrame(rgb, depth, raw.astype(np.float32), intr)
