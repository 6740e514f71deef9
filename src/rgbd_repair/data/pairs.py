"""Training samples: (input, target) pairs drawn from the frame stores."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..classical.fills import initial_fill, nearest_fill
from ..classical.upsampling import sr_base
from ..core.errors import RgbdError
from ..core.sampling import DOWNSAMPLERS, downsample
from ..io.depth import read_depth
from ..io.images import read_rgb
from ..io.index import Frame
from ..nn.super_resolution import guided_inputs
from .augment import (
    _crop_flip,
    border_band_holes,
    border_sample_holes,
    border_widths,
    completion_holes,
    edge_crop,
    photometric_jitter,
    sensor_jitter,
    zoom_frame,
)
from .holes import HoleGenerator, full_bands
from .sources import (
    COMPLETION_TRAIN,
    GUIDED_SR_SOURCES,
    OWN_HOLES_MIN,
    SR_TRAIN_GRIDS,
    FrameStore,
    _require_train,
    draw_frame,
)


@dataclass
class CompletionPairs:
    """Completion pairs: a dense reference with synthetic holes cut out.

    ``sample(n)`` returns tensors ``depth`` (1,h,w, metres, 0 in holes), ``mask`` (1,h,w, 1 =
    kept), ``target`` (1,h,w, metres), ``rgb`` (3,h,w, 0..255) and ``base`` (1,h,w, the initial
    fill the network corrects, see :func:`rgbd_repair.classical.fills.initial_fill`).
    """

    frames: list[Frame]
    holes: HoleGenerator
    crop: tuple[int, int] | None = (256, 256)
    seed: int = 0

    def __post_init__(self) -> None:
        _require_train(self.frames)

    def sample(self, n: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, n])
        f = self.frames[int(rng.integers(len(self.frames)))]
        rgb, ref = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
        hidden = self.holes(ref, rgb, rng) | (ref <= 0)
        rgb, ref, hidden = _crop_flip(rng, [rgb, ref, hidden], self.crop)
        if hidden.all():  # keep one measured pixel so the pair is well posed
            hidden[hidden.shape[0] // 2, hidden.shape[1] // 2] = False
        mask = (~hidden).astype(np.float32)
        depth = (ref * mask).astype(np.float32)
        return {
            "depth": torch.from_numpy(depth)[None],
            "base": torch.from_numpy(initial_fill(depth))[None],
            "mask": torch.from_numpy(mask)[None],
            "target": torch.from_numpy(ref)[None],
            "rgb": torch.from_numpy(rgb.astype(np.float32)).permute(2, 0, 1),
        }


@dataclass
class SRPairs:
    """Super-resolution pairs: a frame (RGB and dense depth) and its down-sampling by ``scale``.

    The down-sampler is drawn per sample from ``samplers`` (nearest as the paper trained, and
    bilinear / bicubic so that the network does not learn to invert one sampler). ``crop`` is
    the high-resolution crop (a multiple of ``scale``). ``sample(n)`` returns ``lr`` (4,h,w),
    ``hr`` (4,H,W) and ``base`` (4,H,W, :func:`rgbd_repair.classical.upsampling.sr_base` guided by the
    high-resolution colour) as colour 0..255 and depth metres (normalise with ``models.to_rgbd``).
    """

    frames: list[Frame]
    scale: int = 4
    crop: tuple[int, int] | None = (128, 128)
    samplers: tuple[str, ...] = DOWNSAMPLERS
    seed: int = 0

    def __post_init__(self) -> None:
        _require_train(self.frames)
        if self.crop is not None and (self.crop[0] % self.scale or self.crop[1] % self.scale):
            raise ValueError("crop must be a multiple of scale")

    def sample(self, n: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, n])
        f = self.frames[int(rng.integers(len(self.frames)))]
        rgb, ref = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
        rgb, ref = _crop_flip(rng, [rgb, ref], self.crop)
        h, w = (ref.shape[0] // self.scale) * self.scale, (ref.shape[1] // self.scale) * self.scale
        rgb, ref = rgb[:h, :w], ref[:h, :w]
        method = self.samplers[int(rng.integers(len(self.samplers)))]
        rgb_lr = downsample(rgb, self.scale, method)
        ref_lr = downsample(ref, self.scale, method, depth=True)
        hr = np.concatenate([rgb.astype(np.float32), ref[:, :, None]], 2)
        lr = np.concatenate([rgb_lr.astype(np.float32), ref_lr[:, :, None]], 2)
        base = sr_base(rgb_lr, ref_lr, self.scale, rgb)
        return {"lr": torch.from_numpy(lr).permute(2, 0, 1), "hr": torch.from_numpy(hr).permute(2, 0, 1),
                "base": torch.from_numpy(base).permute(2, 0, 1)}


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


def guided_sr_example(rgb: np.ndarray, ref: np.ndarray, scale: int, method: str, grid: str,
                      base: str = "bicubic"):
    """One guided super-resolution example from a frame: ``(x, mu, lr)`` with ``x, mu`` from
    :func:`rgbd_repair.nn.super_resolution.guided_inputs` ((6,H,W) and (1,1,1); ``base`` the network's) for the reference's size
    cropped to what the grid covers, and ``lr`` the low-resolution depth (metres, holes filled
    with the nearest valid value). The reference is down-sampled by ``method`` on ``grid``."""

    lr = downsample(ref, scale, method, depth=True, grid=grid)
    if (lr == 0).any() and (lr > 0).any():
        lr = nearest_fill(None, lr)
    H, W = lr.shape[0] * scale, lr.shape[1] * scale
    t_rgb = torch.from_numpy(np.ascontiguousarray(rgb[:H, :W], dtype=np.float32)).permute(2, 0, 1)[None]
    x, mu = guided_inputs(t_rgb, torch.from_numpy(lr.astype(np.float32))[None, None], scale, grid, base=base)
    return x[0], mu[0], lr


@dataclass
class GuidedSRPairs:
    """Training pairs for :class:`rgbd_repair.nn.super_resolution.GuidedSR`, drawn from a :class:`FrameStore`.

    Each sample draws a source (``GUIDED_SR_SOURCES`` weights), a frame, a scale from
    ``scales``, a pixel grid (center / corner, half each; ``grid`` ``center`` or ``corner``
    trains a network for that grid only), a down-sampler (bicubic half the
    time, else nearest or bilinear; with ``corner_point`` > 0, a corner-grid sample is
    point-sampled, every s-th pixel, with that probability and drawn from the mix otherwise),
    a depth scaling factor in [0.6, 1.6] (so that no sensor's range is special) and a
    horizontal flip; with ``jitter``, the colour as another camera could have taken it
    (:func:`photometric_jitter`, drawn from its own stream: the rest of the sample stays the
    same). The low resolution is computed on a crop with a
    margin of ``4 * scale`` pixels, so that the crop's edge does not change it; ``base`` is the
    network's (:data:`rgbd_repair.nn.super_resolution.SR_BASES`). ``sample(n)``:
    ``x`` (6, c, c), ``mu`` (1, 1, 1), ``target`` (1, c, c) metres, ``valid`` (1, c, c)."""

    stores: dict[str, FrameStore]
    crop: int = 128
    scales: tuple[int, ...] = (2, 4, 8)
    scale_weights: tuple[float, ...] = (0.35, 0.45, 0.2)
    seed: int = 0
    corner_point: float = 0.0
    grid: str = "both"
    base: str = "bicubic"
    jitter: bool = False

    def __post_init__(self) -> None:
        if self.grid not in SR_TRAIN_GRIDS:
            raise RgbdError(f"grid must be both, center or corner, got {self.grid!r}")

    def sample(self, n: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, n])
        store, k = draw_frame(rng, self.stores, GUIDED_SR_SOURCES)
        rgb, ref = store.rgb[k], store.depth[k]
        s = int(rng.choice(self.scales, p=np.asarray(self.scale_weights) / sum(self.scale_weights)))
        grid = "center" if rng.random() < 0.5 else "corner"
        grid = grid if self.grid == "both" else self.grid  # the draw stays, so the rest of the sample does too
        method = "bicubic" if rng.random() < 0.5 else ("nearest" if rng.random() < 0.5 else "bilinear")
        if self.corner_point and grid == "corner":  # its own draw: the rest of the sample stays the same
            method = "nearest" if np.random.default_rng([self.seed, n, 3]).random() < self.corner_point else method
        pad = 4 * s
        size = self.crop + 2 * pad
        h, w = ref.shape
        y = s * int(rng.integers(0, (h - size) // s + 1))
        x0 = s * int(rng.integers(0, (w - size) // s + 1))
        ref_c = ref[y : y + size, x0 : x0 + size] * np.float32(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
        rgb_c = rgb[y : y + size, x0 : x0 + size]
        if rng.random() < 0.5:
            ref_c, rgb_c = ref_c[:, ::-1], rgb_c[:, ::-1]
        ref_c, rgb_c = np.ascontiguousarray(ref_c), np.ascontiguousarray(rgb_c)
        if self.jitter:
            rgb_c = photometric_jitter(rgb_c, np.random.default_rng([self.seed, n, 5]))
        if not (ref_c > 0).any():
            ref_c = np.full_like(ref_c, 1.0)
        xin, mu, _ = guided_sr_example(rgb_c, ref_c, s, method, grid, self.base)
        sl = slice(pad, pad + self.crop)
        target = torch.from_numpy(ref_c[sl, sl])[None]
        return {"x": xin[:, sl, sl].contiguous(), "mu": mu, "target": target, "valid": (target > 0).float()}


@dataclass
class GuidedCompletionPairs:
    """Training pairs for :class:`rgbd_repair.nn.completion.GuidedCompletion`, drawn from
    :class:`FrameStore` s.

    Each training step draws a sampling step ``s`` (:meth:`grid`, with the probabilities of
    ``grids``: every ``s``-th pixel, as the Repairer's ``completion_scale`` runs it) and a crop
    (:meth:`crop_at`: ``crop``, smaller where a frame's every ``s``-th pixels are fewer); each
    sample draws a source (``COMPLETION_TRAIN`` weights) and a frame, then hides pixels: on frames with their own holes, those grown by the evaluation
    protocol (and half the time the synthetic holes of ``holes`` too); on dense references,
    ``holes`` (real hole maps grown, shadow bands, dark surfaces, far range, blobs); then a crop
    and its horizontal flip. With ``augment``, a quarter of the crops also lose a band along one
    or two of their edges (:func:`border_band_holes`) and the colour is jittered
    (:func:`photometric_jitter`), for sensors and cameras not in training. With probability
    ``border`` a sample is a *border sample* (drawn from its own stream): the grown holes shift
    up to 8 cells instead of 3, holes against the frame's real edges are added
    (:func:`border_sample_holes`) and the crop lies against a real edge (:func:`edge_crop`), so the
    network learns the frame's edge, with its sensor bands, and not only a crop's; with probability
    ``full_bands`` a border sample's frame also loses full-length bands on one or two edges
    (:func:`rgbd_repair.data.holes.full_bands`, 8-48 pixels), widened inward with its own bands, as
    a registered Kinect v1's map has them and no train sensor's does; with probability
    ``upside_down`` the sample is turned upside down, so that the network does not take for granted
    that the floor lies at the bottom of the frame (a wrist or ceiling camera, a frame of a tabletop
    close-up); with probability ``zoom`` the frame is first magnified 1.25-3.5x about a random point
    (:func:`zoom_frame`), as a camera with a longer focal length would see it. ``sample(n, s)``:
    ``depth`` (1,c,c) metres (0 = missing), ``mask``, ``rgb`` (3,c,c) 0..255, ``base`` (1,c,c)
    the nearest-valid-pixel fill of the crop (metres), ``target`` (1,c,c) metres and ``scored``
    (1,c,c): hidden pixels with a measured reference."""

    stores: dict[str, FrameStore]
    holes: HoleGenerator
    donors: list[np.ndarray]
    crop: int = 192
    grids: dict[int, float] = field(default_factory=lambda: {1: 0.75, 2: 0.25})
    seed: int = 0
    augment: bool = False
    fill_step: int = 1  # > 1: ``base`` is the fill of the crop's every fill_step-th pixel (a GuidedCompletion with that step)
    fill: str = "nearest"  # the fill ``base`` is (a GuidedCompletion's ``fill``: nearest, or nearest+propagation, 2 channels)
    border: float = 0.0  # the probability of a border sample (see the class)
    sensor: float = 0.0  # the probability of :func:`sensor_jitter` on a sample
    colour_dropout: float = 0.0  # the probability that a sample's colour is a constant grey (no colour at all)
    full_bands: float = 0.0  # the probability that a border sample's frame has full-length bands (see the class)
    upside_down: float = 0.0  # the probability that a sample is turned upside down (a camera mounted so)
    zoom: float = 0.0  # the probability that a sample's frame is magnified (a narrow-field camera, see the class)
    ZOOM_RANGE = (1.25, 3.5)  # the magnifications drawn (log-uniform)

    def __post_init__(self) -> None:
        self.min_side = min(min(d.shape) for st in self.stores.values() for d in st.depth)
        if self.min_side < self.crop:
            raise RgbdError(f"a training frame of {self.min_side} pixels is smaller than the {self.crop}-pixel crop")
        self.grids = {int(s): float(p) for s, p in self.grids.items() if float(p) > 0 and self.crop_at(int(s)) > 0}
        if not self.grids:
            raise RgbdError("no sampling step in grids fits the training frames; use {1: 1.0}")

    def crop_at(self, s: int) -> int:
        """The crop on every ``s``-th pixel: ``crop``, or the largest multiple of 16 that the
        smallest frame's grid holds (0: none)."""
        return min(self.crop, self.min_side // s // 16 * 16) if s > 1 else self.crop

    MAX_BATCH_FACTOR = 16  # a step on a smaller crop takes at most this many times the batch

    def batch_at(self, s: int, batch: int) -> int:
        """The samples of a step on every ``s``-th pixel: ``batch`` times the pixels lost to the
        smaller crop (the same pixels a step), at most ``MAX_BATCH_FACTOR`` times."""
        return batch * min((self.crop // self.crop_at(s)) ** 2, self.MAX_BATCH_FACTOR)

    def grid(self, step: int) -> int:
        """The sampling step of training step ``step`` (a pure function of the seed and step)."""
        steps = sorted(self.grids)
        p = np.array([self.grids[s] for s in steps])
        return int(np.random.default_rng([self.seed, step, 1]).choice(steps, p=p / p.sum()))

    def _stream(self, n: int, s: int, k: int, p: float) -> np.random.Generator | None:
        """Sample ``n``'s own random stream ``k`` when its first draw falls below ``p`` (an option
        taken with probability ``p``; else None): an option draws from its stream only, so the
        rest of the sample stays what the sampler without it draws."""
        if not p:
            return None
        rng = np.random.default_rng([self.seed, n, s, k])
        return rng if rng.random() < p else None

    def sample(self, n: int, s: int = 1) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, n, s])
        store, k = draw_frame(rng, self.stores, COMPLETION_TRAIN)
        rgb, ref = store.rgb[k], store.depth[k]
        zr = self._stream(n, s, 9, self.zoom)  # a narrow-field camera
        if zr is not None:
            z = float(np.exp(zr.uniform(*np.log(self.ZOOM_RANGE))))
            rgb, ref = zoom_frame(rgb, ref, z, float(zr.random()), float(zr.random()))
        c = self.crop_at(s)
        if s > 1:
            oy, ox = (int(v) for v in rng.integers(0, s, 2))
            rgb, ref = rgb[oy::s, ox::s], ref[oy::s, ox::s]
        edge = self._stream(n, s, 3, self.border)  # a border sample
        if (ref <= 0).mean() >= OWN_HOLES_MIN:
            hidden = completion_holes(ref, rng, self.donors, 8 // s, 8 if edge is not None else 3)
            if rng.random() < 0.5:
                hidden |= self.holes(ref, rgb, rng)
        else:
            hidden = self.holes(ref, rgb, rng)
        if edge is not None:
            fb = self._stream(n, s, 7, self.full_bands)  # full-length bands
            bands = full_bands(ref.shape, fb, *border_widths(s)) if fb is not None else None
            hidden |= border_sample_holes(ref, edge, s, bands)
        hidden &= ref > 0
        h, w = ref.shape
        for _ in range(8):  # a crop with something measured and something to score
            y, x = int(rng.integers(0, h - c + 1)), int(rng.integers(0, w - c + 1))
            if edge is not None:
                y, x = edge_crop(edge, h, w, c)
            known = (ref[y : y + c, x : x + c] > 0) & ~hidden[y : y + c, x : x + c]
            if known.mean() > 0.05 and hidden[y : y + c, x : x + c].mean() > 0.01:
                break
        win = (slice(y, y + c), slice(x, x + c))
        # augmentation draws from its own stream: the frame, holes, crop and flip stay the plain sampler's
        aug = np.random.default_rng([self.seed, n, s, 2]) if self.augment else None
        if aug is not None and aug.random() < 0.25:
            hidden[win] |= border_band_holes((c, c), aug, max(32 // s, 2)) & (ref[win] > 0)
        raw = np.where(hidden | (ref <= 0), 0, ref)[win].astype(np.float32)
        if not (raw > 0).any():  # keep one measured pixel so the pair is well posed
            raw[c // 2, c // 2] = max(float(ref[win].max()), 1.0)
        target = ref[win]
        if self.sensor:  # another sensor's range, quantisation and noise, from a stream of its own
            raw, target = sensor_jitter(raw, target, np.random.default_rng([self.seed, n, s, 4]), self.sensor)
        arrays = [raw, target, hidden[win], rgb[win]]
        if rng.random() < 0.5:
            arrays = [a[:, ::-1] for a in arrays]
        if self._stream(n, s, 8, self.upside_down) is not None:
            arrays = [a[::-1] for a in arrays]
        raw, target, scored, rgb = (np.ascontiguousarray(a) for a in arrays)
        if aug is not None:
            rgb = photometric_jitter(rgb, aug)
        if self._stream(n, s, 6, self.colour_dropout) is not None:
            rgb = np.full(rgb.shape, 128.0, np.float32)
        k = self.fill_step
        base = initial_fill(raw[::k, ::k] if k > 1 else raw, self.fill, rgb[::k, ::k] if k > 1 else rgb)
        return {"depth": torch.from_numpy(raw)[None], "mask": torch.from_numpy((raw > 0).astype(np.float32))[None],
                "rgb": torch.from_numpy(rgb.astype(np.float32)).permute(2, 0, 1), "base": torch.from_numpy(np.atleast_3d(base)).permute(2, 0, 1),
                "target": torch.from_numpy(target)[None], "scored": torch.from_numpy(scored.astype(np.float32))[None]}
