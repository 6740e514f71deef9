"""Training pairs over the shared frames' ``index.csv``.

Every sample is a pure function of ``(seed, sample number)``: training resumes exactly and
data-parallel ranks draw disjoint, reproducible samples. Only frames of the ``train`` split
can enter training (the constructors refuse any other), and the last ``VAL_FRAMES`` NYU-v2
train frames are held out for validation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .baselines import initial_fill, sr_base
from .errors import RgbdError
from .holes import HoleGenerator, border_touching_holes, fit_mask, full_bands, grow_hole_map, own_band_holes
from .io import Frame, read_depth, read_index, read_rgb
from .sampling import DOWNSAMPLERS, downsample

__all__ = ["VAL_FRAMES", "training_frames", "hole_bank", "CompletionPairs", "SRPairs", "collate", "FrameStore",
           "guided_sr_frames", "GuidedSRPairs", "completion_frames", "completion_donors", "sensor_hole_maps",
           "completion_holes", "border_band_holes", "photometric_jitter", "GuidedCompletionPairs", "COMPLETION_TRAIN",
           "COMPLETION_FOLDS", "fold_of", "SOURCE_KINDS", "border_sample_holes", "border_widths", "edge_crop",
           "sensor_jitter", "zoom_frame", "MemoryFrame"]

VAL_FRAMES = 40
REFERENCE_SOURCE = "nyuv2"        # dense (hole-filled) references
HOLE_SOURCES = ("7scenes_redkitchen", "realsense_d435")  # real hole patterns (Kinect v1, D435), train split only


def training_frames(data_dir: str | Path, source: str = REFERENCE_SOURCE) -> tuple[list[Frame], list[Frame]]:
    """``(train, val)`` frames of ``source``'s train split; val = its last ``VAL_FRAMES``."""
    frames = read_index(data_dir, source=source, split="train")
    if len(frames) <= VAL_FRAMES:
        raise RgbdError(f"{data_dir}: only {len(frames)} train frames of {source}; need more than {VAL_FRAMES}")
    return frames[:-VAL_FRAMES], frames[-VAL_FRAMES:]


def _require_train(frames: list[Frame]) -> None:
    bad = [f.key for f in frames if f.split != "train"]
    if bad:
        raise RgbdError(f"refusing to train on {len(bad)} frames outside the train split (e.g. {bad[0]})")


def hole_bank(data_dir: str | Path, sources=HOLE_SOURCES, min_fraction: float = 0.01,
              max_fraction: float = 0.4) -> list[np.ndarray]:
    """Real hole maps (depth == 0) of the 16-bit train-split sensor frames."""
    frames = [f for s in sources for f in read_index(data_dir, source=s, split="train")]
    _require_train(frames)
    bank = []
    for f in frames:
        holes = read_depth(f.depth_path, f.depth_format, validate=False) == 0
        if min_fraction <= holes.mean() <= max_fraction:
            bank.append(holes)
    return bank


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


@dataclass
class CompletionPairs:
    """Completion pairs: a dense reference with synthetic holes cut out.

    ``sample(n)`` returns tensors ``depth`` (1,h,w, metres, 0 in holes), ``mask`` (1,h,w, 1 =
    kept), ``target`` (1,h,w, metres), ``rgb`` (3,h,w, 0..255) and ``base`` (1,h,w, the initial
    fill the network corrects, see :func:`rgbd_repair.baselines.initial_fill`).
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
    ``hr`` (4,H,W) and ``base`` (4,H,W, :func:`rgbd_repair.baselines.sr_base` guided by the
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


# ----------------------------------------------------------------------------- guided super-resolution

GUIDED_SR_SOURCES = {"nyuv2": 0.6, "rgbdd": 0.4}  # training sources and how often a sample draws from each
# how the low resolution of each pixel grid is made for validation: the literature's bicubic
# down-sampling on the center grid, every s-th pixel on the corner grid
SR_GRID_PROTOCOL = {"center": "bicubic", "corner": "nearest"}
SR_TRAIN_GRIDS = ("both", *SR_GRID_PROTOCOL)  # what a GuidedSR can be trained (and validated) on
GUIDED_SR_VAL = {"nyuv2": VAL_FRAMES, "rgbdd": 25, "7scenes_redkitchen": 40}  # held-out validation frames


def guided_sr_frames(data_dir: str | Path) -> tuple[dict[str, list[Frame]], list[Frame]]:
    """``(train frames by source, validation frames)`` for :class:`GuidedSRPairs`: the last
    ``GUIDED_SR_VAL[s]`` train-split frames of NYU-v2 and RGB-D-D and the first 40 of 7-Scenes
    (never trained on) are held out; nothing of a test split is read. A source absent from the
    index is left out."""
    train: dict[str, list[Frame]] = {}
    val: list[Frame] = []
    for s, n in GUIDED_SR_VAL.items():
        fs = read_index(data_dir, source=s, split="train")
        if not fs:
            continue
        if len(fs) <= n and s in GUIDED_SR_SOURCES:
            raise RgbdError(f"{data_dir}: only {len(fs)} train frames of {s}; need more than {n}")
        if s in GUIDED_SR_SOURCES:
            train[s], val = fs[:-n], val + fs[-n:]
        else:
            val += fs[:n]
    if not train:
        raise RgbdError(f"{data_dir}: no train frames of {sorted(GUIDED_SR_SOURCES)} in index.csv")
    for fs in train.values():
        _require_train(fs)
    return train, val


def draw_frame(rng: np.random.Generator, stores: dict[str, "FrameStore"], weights: dict[str, float]):
    """``(store, index)``: a source drawn by ``weights`` (1 for a source not named), then one of its frames."""
    names = list(stores)
    p = np.array([weights.get(s, 1.0) for s in names], np.float64)
    store = stores[names[int(rng.choice(len(names), p=p / p.sum()))]]
    return store, int(rng.integers(len(store)))


@dataclass
class MemoryFrame:
    """A frame already decoded (a recording's, :mod:`rgbd_repair.recordings`), standing in for an
    index :class:`rgbd_repair.io.Frame` wherever frames are only loaded (:class:`FrameStore`,
    :class:`rgbd_repair.training.CompletionValidator`, :func:`rgbd_repair.training.adapt`)."""

    source: str
    frame: str
    rgb: np.ndarray  # uint8 HxWx3
    depth: np.ndarray  # float32 metres, 0 = missing

    @property
    def key(self) -> str:
        return f"{self.source}/{self.frame}"

    def load(self) -> tuple[np.ndarray, np.ndarray]:
        return self.rgb, self.depth


class FrameStore:
    """Decoded frames held in memory (uint8 colour, float32 metres) so that a training step
    reads no file: the training cache. About 2 MB a 640x480 frame."""

    def __init__(self, frames: list[Frame], progress: bool = False) -> None:
        from tqdm import tqdm

        self.frames = frames
        self.rgb, self.depth = [], []
        for f in tqdm(frames, desc="load frames", unit="frame", disable=not progress):
            rgb, d = f.load()
            h, w = min(rgb.shape[0], d.shape[0]), min(rgb.shape[1], d.shape[1])
            self.rgb.append(np.ascontiguousarray(rgb[:h, :w]))
            self.depth.append(np.ascontiguousarray(d[:h, :w]))

    def __len__(self) -> int:
        return len(self.frames)


def guided_sr_example(rgb: np.ndarray, ref: np.ndarray, scale: int, method: str, grid: str,
                      base: str = "bicubic"):
    """One guided super-resolution example from a frame: ``(x, mu, lr)`` with ``x, mu`` from
    :func:`rgbd_repair.models.guided_inputs` ((6,H,W) and (1,1,1); ``base`` the network's) for the reference's size
    cropped to what the grid covers, and ``lr`` the low-resolution depth (metres, holes filled
    with the nearest valid value). The reference is down-sampled by ``method`` on ``grid``."""
    from .baselines import nearest_fill
    from .models import guided_inputs

    lr = downsample(ref, scale, method, depth=True, grid=grid)
    if (lr == 0).any() and (lr > 0).any():
        lr = nearest_fill(None, lr)
    H, W = lr.shape[0] * scale, lr.shape[1] * scale
    t_rgb = torch.from_numpy(np.ascontiguousarray(rgb[:H, :W], dtype=np.float32)).permute(2, 0, 1)[None]
    x, mu = guided_inputs(t_rgb, torch.from_numpy(lr.astype(np.float32))[None, None], scale, grid, base=base)
    return x[0], mu[0], lr


@dataclass
class GuidedSRPairs:
    """Training pairs for :class:`rgbd_repair.models.GuidedSR`, drawn from a :class:`FrameStore`.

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
    network's (:data:`rgbd_repair.models.SR_BASES`). ``sample(n)``:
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


# ----------------------------------------------------------------------------- guided completion

# training sources and how often a sample draws from each: dense references (NYU-v2's filled
# Kinect v1 frames, RGB-D-D's ToF) get synthetic holes; the sensor frames with their own holes
# (7-Scenes Kinect v1, RealSense D435) get the evaluation protocol's grown holes, scored only
# where the sensor measured
COMPLETION_TRAIN = {"nyuv2": 0.35, "rgbdd": 0.2, "7scenes_redkitchen": 0.2, "realsense_d435": 0.25}
# held-out validation frames: (how many, from the end or the start of the train split)
COMPLETION_VAL = {"nyuv2": (VAL_FRAMES, "last"), "rgbdd": (25, "last"), "7scenes_redkitchen": (40, "first"),
                  "realsense_d435": (16, "last")}
OWN_HOLES_MIN = 0.005  # a frame with at least this fraction missing is scored on its own holes

# the unseen-frame yardstick's folds, by camera kind (SPEC "Generalisation"): a fold network
# trains on the train splits outside one fold (``holdout`` in a config) and scores that fold
COMPLETION_FOLDS = {
    "structured_light": ("nyuv2", "7scenes_redkitchen", "tum_fr1_xyz", "sun3d", "redwood"),  # Kinect v1, Xtion, PrimeSense
    "tof_stereo": ("rgbdd", "realsense_d435", "middlebury"),  # time of flight, active stereo, structured-light stereo
}


# each shared source's camera kind (rgbd_repair.cameras.Camera.kind): the error head's bound is
# calibrated per kind on the validation frames (tools/calibrate_bounds.py)
SOURCE_KINDS = {"nyuv2": "structured_light", "7scenes_redkitchen": "structured_light", "tum_fr1_xyz": "structured_light",
                "sun3d": "structured_light", "redwood": "structured_light", "rgbdd": "tof",
                "realsense_d435": "stereo", "middlebury": "stereo"}


def fold_of(source: str) -> str:
    """The :data:`COMPLETION_FOLDS` fold a source belongs to."""
    for fold, sources in COMPLETION_FOLDS.items():
        if source in sources:
            return fold
    raise RgbdError(f"source {source!r} is in no completion fold; add it to COMPLETION_FOLDS")


def completion_frames(data_dir: str | Path, holdout: str = "") -> tuple[dict[str, list[Frame]], list[Frame]]:
    """``(train frames by source, validation frames)`` for :class:`GuidedCompletionPairs`
    (``COMPLETION_TRAIN``; ``COMPLETION_VAL`` holds out 121 frames of 4 sources, at most a
    quarter of a source). Sources absent from the index are left out; only train splits are read.
    ``holdout`` names a :data:`COMPLETION_FOLDS` fold whose sources are neither trained nor
    validated on (a fold network of the unseen-frame yardstick)."""
    if holdout and holdout not in COMPLETION_FOLDS:
        raise RgbdError(f"unknown holdout fold {holdout!r}; one of {', '.join(COMPLETION_FOLDS)}")
    train: dict[str, list[Frame]] = {}
    val: list[Frame] = []
    for s, (n, where) in COMPLETION_VAL.items():
        if holdout and s in COMPLETION_FOLDS[holdout]:
            continue
        fs = read_index(data_dir, source=s, split="train")
        if len(fs) < 4:
            continue
        _require_train(fs)
        n = min(n, len(fs) // 4)
        train[s], held = (fs[:-n], fs[-n:]) if where == "last" else (fs[n:], fs[:n])
        val += held
    if not train:
        raise RgbdError(f"{data_dir}: no train frames of {sorted(COMPLETION_VAL)} in index.csv")
    return train, val


HOLE_BANK_MISSING = (0.01, 0.5)  # a sensor frame's hole map enters the hole bank missing this share of its pixels


def sensor_hole_maps(depths, lo: float = HOLE_BANK_MISSING[0], hi: float = HOLE_BANK_MISSING[1]) -> list[np.ndarray]:
    """The hole maps (depth == 0) of the sensor ``depths`` missing between ``lo`` and ``hi`` of
    their pixels: the holes that training and validation draw from (and grow, shift, hide)."""
    return [d <= 0 for d in depths if lo <= (d <= 0).mean() <= hi]


def completion_donors(stores: dict[str, "FrameStore"], lo: float = HOLE_BANK_MISSING[0],
                      hi: float = HOLE_BANK_MISSING[1]) -> list[np.ndarray]:
    """``sensor_hole_maps`` of the stored sensor frames: the hole bank of guided completion's
    training and validation."""
    return sensor_hole_maps((d for st in stores.values() for d in st.depth), lo, hi)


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
    import cv2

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
    import cv2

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
    """The pixels to hide in a frame, by the evaluation protocol (:func:`rgbd_repair.holes.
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
    (:func:`rgbd_repair.holes.own_band_holes`), else a band on every edge
    (:func:`rgbd_repair.holes.border_touching_holes`), 8-48 full-resolution pixels deep. With
    ``bands`` (full-length bands, :func:`rgbd_repair.holes.full_bands`), always those and the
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


@dataclass
class GuidedCompletionPairs:
    """Training pairs for :class:`rgbd_repair.models.GuidedCompletion`, drawn from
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
    (:func:`rgbd_repair.holes.full_bands`, 8-48 pixels), widened inward with its own bands, as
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
