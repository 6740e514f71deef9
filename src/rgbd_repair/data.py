"""Training pairs over the shared frames' ``index.csv``.

Every sample is a pure function of ``(seed, sample number)``: training resumes exactly and
data-parallel ranks draw disjoint, reproducible samples. Only frames of the ``train`` split
can enter training (the constructors refuse any other), and the last ``VAL_FRAMES`` NYU-v2
train frames are held out for validation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .baselines import initial_fill, sr_base
from .errors import RgbdError
from .holes import HoleGenerator
from .io import Frame, read_depth, read_index, read_rgb
from .sampling import DOWNSAMPLERS, downsample

__all__ = ["VAL_FRAMES", "training_frames", "hole_bank", "CompletionPairs", "SRPairs", "collate"]

VAL_FRAMES = 40
REFERENCE_SOURCE = "nyuv2"        # dense (hole-filled) references
HOLE_SOURCES = ("7scenes_redkitchen",)  # real hole patterns, train split only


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
