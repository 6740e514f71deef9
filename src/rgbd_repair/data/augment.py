"""Augmentations and hole geometries of training samples."""

from __future__ import annotations

import cv2
import numpy as np

from .holes import border_touching_holes, fit_mask, grow_hole_map, own_band_holes
from .sources import OWN_HOLES_MIN


def _crop_flip(rng: np.random.Generator, arrays: list[np.ndarray], crop: tuple[int, int] | None) -> list[np.ndarray]:
    h, w = arrays[0].shape[:2]
    if crop is not None:
        ch, cw = min(crop[0], h), min(crop[1], w)
        y = int(rng.integers(0, h - ch + 1))
        x = int(rng.integers(0, w - cw + 1))
        arrays = [a[y : y + ch, x : x + cw] for a in arrays]
    if rng.random() < 0.5:
        arrays = [a[:, ::-1] for a in arrays]
    return [np.ascontiguousarray(a) for a in arrays]


def border_band_holes(shape: tuple[int, int], rng: np.random.Generator, max_width: int = 32) -> np.ndarray:
    """One or two bands along the edges of an image (1 to ``max_width`` pixels wide): the
    invalid margins that sensors leave at a frame's border (the D435's left band, a registered
    Kinect's frame), which a filled frame must extrapolate into from one side only."""
    h, w = shape
    mask = np.zeros(shape, bool)
    for edge in rng.choice(4, size=int(rng.integers(1, 3)), replace=False):  # top, bottom, left, right
        k = int(rng.integers(1, max(max_width, 1) + 1))
        if edge == 0:
            mask[:k] = True
        elif edge == 1:
            mask[h - k :] = True
        elif edge == 2:
            mask[:, :k] = True
        else:
            mask[:, w - k :] = True
    return mask


def photometric_jitter(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The colour as another camera could have taken it (uint8 in, float32 0..255 out): a
    per-channel gain and a brightness (0.8-1.2, 0.7-1.3), a gamma (0.7-1.4), and at random a grey
    image (10 %), a Gaussian blur (sigma 0.5-1.5, 20 %: motion and focus blur) and sensor noise
    (sigma up to 6 levels, 30 %)."""

    x = rgb.astype(np.float32) / 255.0
    x = np.clip(x * (rng.uniform(0.8, 1.2, 3) * rng.uniform(0.7, 1.3)).astype(np.float32), 0.0, 1.0)
    x = x ** np.float32(rng.uniform(0.7, 1.4))
    if rng.random() < 0.1:
        x = np.repeat(x.mean(2, keepdims=True), 3, 2)
    if rng.random() < 0.2:
        x = cv2.GaussianBlur(x, (0, 0), float(rng.uniform(0.5, 1.5)))
    x = 255.0 * x
    if rng.random() < 0.3:
        x = x + rng.normal(0.0, rng.uniform(0.0, 6.0), x.shape).astype(np.float32)
    return np.clip(x, 0.0, 255.0).astype(np.float32)


def sensor_jitter(raw: np.ndarray, target: np.ndarray, rng: np.random.Generator, p: float = 1.0):
    """``(raw, target)`` as another depth sensor could have seen the scene, with probability
    ``p``: both scaled by a factor from 0.6-1.6 (another depth range), and the measured pixels
    of ``raw`` quantised in disparity like a structured-light camera (a step of 1-3e-3 / m, half
    the time: Kinect v1 and Xtion read about 2.85e-3, a 2.9 cm step at 3.2 m) and given noise that
    grows with the square of depth (sigma up to 2e-3 z^2 m, half the time: stereo and structured
    light). ``target`` (what the holes are scored against) is only scaled."""
    if rng.random() >= p:
        return raw, target
    k = np.float32(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
    raw, target = raw * k, target * k
    valid = raw > 0
    z = raw[valid]
    if rng.random() < 0.5:
        step = np.float32(rng.uniform(1e-3, 3e-3))
        z = 1.0 / np.maximum(np.round((1.0 / z) / step), 1.0) / step
    if rng.random() < 0.5:
        z = z + rng.normal(0.0, 1.0, z.shape).astype(np.float32) * np.float32(rng.uniform(0, 2e-3)) * z * z
    raw = raw.copy()
    raw[valid] = np.maximum(z, 1e-3).astype(np.float32)
    return raw, target.astype(np.float32)


def zoom_frame(rgb: np.ndarray, ref: np.ndarray, z: float, cy: float = 0.5, cx: float = 0.5):
    """``(rgb, ref)`` as a camera with a ``z`` times longer focal length would see the scene from
    the same place: a window of ``1/z`` of each side (its centre at ``cy, cx`` of the room left,
    0..1) magnified back to the frame's size (a narrow-field camera such as Middlebury's, about 3.6x
    a Kinect's focal length). Colour bilinear; depth (metres, 0 = missing) bilinear where the four
    samples are measured and agree (within 1 cm + 1 %), else the nearest sample, so that missing
    pixels stay missing and no depth is made up across a discontinuity."""

    h, w = ref.shape
    wh, ww = max(int(round(h / z)), 2), max(int(round(w / z)), 2)
    y0, x0 = int(round(cy * (h - wh))), int(round(cx * (w - ww)))
    d = np.ascontiguousarray(ref[y0 : y0 + wh, x0 : x0 + ww], dtype=np.float32)
    rgb = cv2.resize(np.ascontiguousarray(rgb[y0 : y0 + wh, x0 : x0 + ww]), (w, h), interpolation=cv2.INTER_LINEAR)
    near = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
    lin = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR)
    full = cv2.resize((d > 0).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) > 0.999
    smooth = full & (np.abs(lin - near) <= 0.01 + 0.01 * near)
    return rgb, np.where(smooth, lin, near).astype(np.float32)


def completion_holes(ref: np.ndarray, rng: np.random.Generator, donors: list[np.ndarray], factor: int = 8,
                     max_shift_cells: int = 3) -> np.ndarray:
    """The pixels to hide in a frame, by the evaluation protocol (:func:`rgbd_repair.data.holes.
    evaluation_holes` with ``factor``): its own hole map grown, or, for a frame without holes,
    a donor's (resized to the frame)."""
    own = ref <= 0
    if own.mean() < OWN_HOLES_MIN:
        own = fit_mask(donors[int(rng.integers(len(donors)))], ref.shape)
    return grow_hole_map(own, rng, factor=factor, dilations=int(rng.integers(1, 3)),
                         max_shift_cells=max_shift_cells) & (ref > 0)


def border_widths(s: int = 1) -> tuple[int, int]:
    """The depth range of the bands of a border sample on every ``s``-th pixel: 8-48
    full-resolution pixels, at least 2-4 grid pixels."""
    return max(8 // s, 2), max(48 // s, 4)


def border_sample_holes(ref: np.ndarray, rng: np.random.Generator, s: int = 1,
                        bands: np.ndarray | None = None) -> np.ndarray:
    """Holes against a frame's real edges, as the unseen-frame yardstick draws them on every
    ``s``-th pixel: half the time the frame's own border bands widened inward
    (:func:`rgbd_repair.data.holes.own_band_holes`), else a band on every edge
    (:func:`rgbd_repair.data.holes.border_touching_holes`), 8-48 full-resolution pixels deep. With
    ``bands`` (full-length bands, :func:`rgbd_repair.data.holes.full_bands`), always those and the
    frame's own bands, widened inward: a hole map of the kind a registered Kinect v1 leaves."""
    lo, hi = border_widths(s)
    if bands is not None:
        return bands | own_band_holes((ref <= 0) | bands, rng, lo, hi)
    if rng.random() < 0.5:
        return own_band_holes(ref <= 0, rng, lo, hi)
    return border_touching_holes(ref.shape, rng, lo, hi)


def edge_crop(rng: np.random.Generator, h: int, w: int, c: int) -> tuple[int, int]:
    """A ``c`` x ``c`` crop of an ``h`` x ``w`` frame against at least one of its real edges
    (a corner a third of the time)."""
    ys, xs = (0, h - c), (0, w - c)
    y, x = int(rng.integers(0, h - c + 1)), int(rng.integers(0, w - c + 1))
    pick = int(rng.integers(3))
    if pick in (0, 2):
        y = ys[int(rng.integers(2))]
    if pick in (1, 2):
        x = xs[int(rng.integers(2))]
    return y, x
