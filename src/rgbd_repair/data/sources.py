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
from tqdm import tqdm

from ..core.errors import RgbdError
from ..io.depth import read_depth
from ..io.index import Frame, read_index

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
        self.frames = frames
        self.rgb, self.depth = [], []
        for f in tqdm(frames, desc="load frames", unit="frame", disable=not progress):
            rgb, d = f.load()
            h, w = min(rgb.shape[0], d.shape[0]), min(rgb.shape[1], d.shape[1])
            self.rgb.append(np.ascontiguousarray(rgb[:h, :w]))
            self.depth.append(np.ascontiguousarray(d[:h, :w]))

    def __len__(self) -> int:
        return len(self.frames)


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


# each shared source's camera kind (rgbd_repair.core.cameras.Camera.kind): the error head's bound is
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
