"""Seeded generator of realistic depth holes, for training pairs and for evaluation.

Every function takes a :class:`numpy.random.Generator`; the same seed gives the same masks.
Masks are boolean HxW with ``True`` = hidden (a pixel the sensor did not measure).

* :func:`grow_hole_map` is the paper's recipe: shrink a real hole map (nearest), shift it by a
  few cells, dilate it repeatedly, grow it back.
* :func:`shadow_band_holes`, :func:`dark_glossy_holes`, :func:`far_range_holes` and
  :func:`blob_holes` add the holes sensors make: projector shadows beside depth
  discontinuities, dark or specular surfaces, out-of-range background, transparent objects.
* :class:`HoleGenerator` mixes them for training.
"""

from __future__ import annotations

import cv2
import numpy as np

_K3 = np.ones((3, 3), np.uint8)


def fit_mask(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Resize (nearest) a mask to ``shape`` if it differs."""
    if mask.shape == shape:
        return mask
    return cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST).astype(bool)


def grow_hole_map(holes: np.ndarray, rng: np.random.Generator, factor: int = 8, dilations: int | None = None,
                  max_shift_cells: int = 3) -> np.ndarray:
    """Shrink ``holes`` by ``factor`` (nearest), shift by up to ``max_shift_cells`` cells, dilate
    ``dilations`` times (random 0-3 if None: the paper's four sizes) and grow it back."""
    h, w = holes.shape
    small = cv2.resize(holes.astype(np.uint8), (max(1, w // factor), max(1, h // factor)),
                       interpolation=cv2.INTER_NEAREST)
    sy, sx = rng.integers(-max_shift_cells, max_shift_cells + 1, size=2)
    small = np.roll(small, (int(sy), int(sx)), axis=(0, 1))
    n = int(rng.integers(0, 4)) if dilations is None else int(dilations)
    if n:
        small = cv2.dilate(small, _K3, iterations=n)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)


def shadow_band_holes(depth: np.ndarray, rng: np.random.Generator, min_jump_m: float = 0.08,
                      width: int | None = None) -> np.ndarray:
    """Bands on the far side of horizontal depth discontinuities, as a projector offset
    sideways from the camera leaves (Kinect v1, Xtion, RealSense D400)."""
    d = depth.astype(np.float32)
    w = int(rng.integers(3, 16)) if width is None else int(width)
    right = bool(rng.integers(0, 2))
    jump = np.zeros_like(d, dtype=bool)
    diff = d[:, 1:] - d[:, :-1]
    if right:  # near on the left, far on the right: shadow spreads right
        jump[:, 1:] = diff > np.maximum(min_jump_m, 0.03 * d[:, :-1])
    else:
        jump[:, :-1] = -diff > np.maximum(min_jump_m, 0.03 * d[:, 1:])
    kernel = np.ones((1, w), np.uint8)
    anchor = (w - 1, 0) if right else (0, 0)
    band = cv2.dilate(jump.astype(np.uint8), kernel, anchor=anchor).astype(bool)
    # the nearest depth within the band's reach, one pixel further to include the occluder
    near = cv2.erode(d, np.ones((1, w + 1), np.uint8), anchor=(w, 0) if right else (0, 0))
    return band & (d > near + min_jump_m * 0.5)


def dark_glossy_holes(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Very dark (absorbing) or saturated (specular) regions of the colour image."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    dark = gray < int(rng.integers(15, 45))
    bright = gray > int(rng.integers(235, 252))
    m = (dark | bright).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _K3)
    return cv2.dilate(m, _K3, iterations=int(rng.integers(0, 3))).astype(bool)


def far_range_holes(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Everything beyond a random maximum range (3.5-6 m), as structured light loses far surfaces."""
    return depth > float(rng.uniform(3.5, 6.0))


def blob_holes(shape: tuple[int, int], rng: np.random.Generator, count: int | None = None) -> np.ndarray:
    """Random filled polygons, standing in for glass, screens and other transparent objects."""
    h, w = shape
    m = np.zeros(shape, np.uint8)
    for _ in range(int(rng.integers(1, 4)) if count is None else count):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        rad = rng.uniform(0.03, 0.18) * min(h, w)
        n = int(rng.integers(4, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rr = rad * rng.uniform(0.5, 1.3, n)
        pts = np.stack([cx + rr * np.cos(ang), cy + rr * np.sin(ang)], 1).astype(np.int32)
        cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


class HoleGenerator:
    """Mixes real hole patterns (grown the paper's way) with sensor-like holes.

    ``bank`` holds real boolean hole maps from 16-bit sensor frames of the training split.
    Calling ``gen(depth, rgb, rng)`` returns a mask covering between ``min_fraction`` and
    ``max_fraction`` of the frame (components are dropped or added until it does).
    """

    def __init__(self, bank: list[np.ndarray] | None = None, min_fraction: float = 0.02,
                 max_fraction: float = 0.6) -> None:
        self.bank = [b.astype(bool) for b in (bank or [])]
        self.min_fraction, self.max_fraction = min_fraction, max_fraction

    def components(self, depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
        shape = depth.shape
        out = []
        if self.bank and rng.random() < 0.85:
            real = self.bank[int(rng.integers(len(self.bank)))]
            if rng.random() < 0.5:
                real = real[:, ::-1]
            out.append(fit_mask(grow_hole_map(real, rng), shape))
        if rng.random() < 0.5:
            out.append(shadow_band_holes(depth, rng))
        if rng.random() < 0.3:
            out.append(dark_glossy_holes(rgb, rng))
        if rng.random() < 0.2:
            out.append(far_range_holes(depth, rng))
        if rng.random() < 0.5 or not out:
            out.append(blob_holes(shape, rng))
        return out

    def __call__(self, depth: np.ndarray, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        mask = np.zeros(depth.shape, bool)
        for comp in self.components(depth, rgb, rng):
            cand = mask | comp
            if cand.mean() <= self.max_fraction:
                mask = cand
        if mask.mean() < self.min_fraction:
            mask |= blob_holes(depth.shape, rng, count=2)
        return mask


def evaluation_holes(real_holes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The SPEC's evaluation protocol: the frame's own hole map shrunk 8x (nearest), shifted by
    a few cells, dilated once or twice and grown back."""
    return grow_hole_map(real_holes, rng, factor=8, dilations=int(rng.integers(1, 3)), max_shift_cells=3)


# hole geometries of the unseen-frame yardstick (SPEC "Generalisation"), beyond what training draws
HOLE_VARIANTS = ("protocol", "shift8", "border", "bands", "large")


# and for validation (training's, never the yardstick): ``full_bands``, a train frame's map given
# the full-length bands of a registered Kinect v1 / Xtion frame, then the ``bands`` geometry
VALIDATION_VARIANTS = HOLE_VARIANTS + ("full_bands",)


def own_border_bands(real_holes: np.ndarray, min_fraction: float = 0.6, max_width: int = 96) -> dict[int, int]:
    """The width in pixels of a frame's own invalid band along each edge (0 top, 1 bottom, 2 left,
    3 right): the leading rows / columns with at least ``min_fraction`` missing (a registered
    Kinect's or Xtion's frame, the D435's left band), at most ``max_width``; edges without one left out."""
    h = real_holes
    lines = {0: h.mean(1), 1: h.mean(1)[::-1], 2: h.mean(0), 3: h.mean(0)[::-1]}
    bands = {}
    for edge, frac in lines.items():
        k = 0
        while k < min(max_width, frac.size) and frac[k] >= min_fraction:
            k += 1
        if k:
            bands[edge] = k
    return bands


def edge_band(shape: tuple[int, int], edge: int, start: int, width: int, span: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """A band ``width`` pixels wide, ``start`` pixels in from ``edge`` (0 top, 1 bottom, 2 left,
    3 right), over the fraction ``span`` of that edge's length."""
    h, w = shape
    m = np.zeros(shape, bool)
    n = h if edge >= 2 else w
    a, b = int(span[0] * n), max(int(span[0] * n) + 1, int(span[1] * n))
    lo, hi = start, start + width
    if edge == 0:
        m[lo:hi, a:b] = True
    elif edge == 1:
        m[max(h - hi, 0) : h - lo, a:b] = True
    elif edge == 2:
        m[a:b, lo:hi] = True
    else:
        m[a:b, max(w - hi, 0) : w - lo] = True
    return m


def border_touching_holes(shape: tuple[int, int], rng: np.random.Generator, min_width: int = 8,
                          max_width: int = 48) -> np.ndarray:
    """A hole against every image edge: on each of the four edges a band ``min_width`` to
    ``max_width`` pixels deep over 30-100 % of the edge's length, at a random place along it."""
    m = np.zeros(shape, bool)
    for edge in range(4):
        length = rng.uniform(0.3, 1.0)
        a = rng.uniform(0.0, 1.0 - length)
        m |= edge_band(shape, edge, 0, int(rng.integers(min_width, max_width + 1)), (a, a + length))
    return m


def own_band_holes(real_holes: np.ndarray, rng: np.random.Generator, min_width: int = 8, max_width: int = 48) -> np.ndarray:
    """The frame's own border bands widened inward by ``min_width`` to ``max_width`` pixels (the
    hidden pixels touch the sensor's invalid band, as on a registered Kinect v1, SUN3D or Redwood
    frame); a frame without a band gets one on a random edge, against the edge itself."""
    bands = own_border_bands(real_holes) or {int(rng.integers(4)): 0}
    m = np.zeros(real_holes.shape, bool)
    for edge, k in bands.items():
        m |= edge_band(real_holes.shape, edge, k, int(rng.integers(min_width, max_width + 1)))
    return m


def full_bands(shape: tuple[int, int], rng: np.random.Generator, min_width: int = 8, max_width: int = 48) -> np.ndarray:
    """Full-length invalid bands ``min_width`` to ``max_width`` pixels deep: on one top-or-bottom
    and one left-or-right edge (70 %), else on one edge: the margins a registered Kinect v1 or
    Xtion frame leaves (TUM, SUN3D and Redwood frames miss their top and right rows), which the
    train sensors' hole maps (the D435, 7-Scenes) seldom hold."""
    edges = [int(rng.integers(2)), 2 + int(rng.integers(2))]
    if rng.random() >= 0.7:
        edges = [edges[int(rng.integers(2))]]
    m = np.zeros(shape, bool)
    for edge in edges:
        m |= edge_band(shape, edge, 0, int(rng.integers(min_width, max_width + 1)))
    return m


def large_holes(real_holes: np.ndarray, rng: np.random.Generator, lo: float = 0.3, hi: float = 0.7,
                factor: int = 8) -> np.ndarray:
    """The frame's hole map shrunk ``factor`` x, shifted up to 8 cells and dilated until it covers
    a fraction of the frame drawn from ``lo`` .. ``hi`` (at most 12 dilations), grown back."""
    target = rng.uniform(lo, hi)
    h, w = real_holes.shape
    small = cv2.resize(real_holes.astype(np.uint8), (max(1, w // factor), max(1, h // factor)),
                       interpolation=cv2.INTER_NEAREST)
    if not small.any():
        small[small.shape[0] // 2, small.shape[1] // 2] = 1
    sy, sx = rng.integers(-8, 9, size=2)
    small = np.roll(small, (int(sy), int(sx)), axis=(0, 1))
    for _ in range(12):
        if small.mean() >= target:
            break
        small = cv2.dilate(small, _K3)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)


def variant_holes(variant: str, real_holes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The pixels to hide for one hole geometry of the yardstick (``HOLE_VARIANTS``): ``protocol``
    the SPEC's (:func:`evaluation_holes`, shifts up to 3 cells), ``shift8`` the same with shifts up
    to 8 cells, ``border`` that plus a hole against every edge (:func:`border_touching_holes`),
    ``bands`` the frame's own border bands widened (:func:`own_band_holes`) plus the protocol's
    holes, ``large`` 30-70 % of the frame (:func:`large_holes`); for validation only
    (``VALIDATION_VARIANTS``) ``full_bands``: the map given :func:`full_bands`, then ``bands``."""
    if variant not in VALIDATION_VARIANTS:
        raise ValueError(f"unknown hole variant {variant!r}; one of {', '.join(VALIDATION_VARIANTS)}")
    if variant == "full_bands":
        real_holes = real_holes | full_bands(real_holes.shape, rng)
        variant = "bands"
    if variant == "protocol":
        return evaluation_holes(real_holes, rng)
    if variant == "large":
        return large_holes(real_holes, rng)
    shifted = grow_hole_map(real_holes, rng, factor=8, dilations=int(rng.integers(1, 3)), max_shift_cells=8)
    if variant == "shift8":
        return shifted
    if variant == "border":
        return shifted | border_touching_holes(real_holes.shape, rng)
    return evaluation_holes(real_holes, rng) | own_band_holes(real_holes, rng)
