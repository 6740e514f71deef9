"""Training of CompletionNet and SuperResolutionNet: resumable, logged, data-parallel.

``rgbd-repair train completion|sr --data DIR --out RUN_DIR [--config FILE] [--resume]``.

The run folder holds ``config.json`` (the resolved configuration), ``checkpoint.pt`` (one
file, overwritten: model, optimiser, step, wall time), ``best.safetensors`` (the weights with
the best validation score, with their config and score as metadata), ``final.safetensors`` (the
weights at the last step) and ``log.jsonl`` (one
JSON object a line: ``kind`` = ``train`` or ``val``; plot it with any tool).

Samples are a pure function of ``(seed, sample number)`` and the model has no randomness, so
``--resume`` continues a run exactly: the same weights as if it had never stopped.

Data-parallel: launch with ``torchrun --nproc_per_node N -m rgbd_repair.cli train ...``; every
rank computes ``batch / N`` of each step's samples and DistributedDataParallel averages the
gradients (gloo on CPU, NCCL on GPU). Rank 0 validates, logs and saves.
"""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch.nn.parallel import DistributedDataParallel
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from .baselines import initial_fill, sr_base
from .data import (OWN_HOLES_MIN, SR_GRID_PROTOCOL, SR_TRAIN_GRIDS, CompletionPairs, FrameStore, GuidedCompletionPairs, GuidedSRPairs, SRPairs,
                   HOLE_BANK_MISSING, collate, completion_donors, completion_frames, completion_holes,
                   guided_sr_example, guided_sr_frames, hole_bank, sensor_hole_maps, training_frames, zoom_frame)
from .errors import RgbdError
from .holes import VALIDATION_VARIANTS, HoleGenerator, fit_mask, variant_holes
from .io import read_depth, read_rgb
from .repairer import COMPLETION_STEPS, Repairer
from .metrics import border_band, depth_errors, rmse_cm_cropped
from .models import DEPTH_SCALE_M, build_model, corrected_base, from_rgbd, to_rgbd
from .sampling import downsample, upsample

__all__ = ["TrainConfig", "load_config", "train", "CompletionValidator"]

TASK_ARCHS = {"completion": ("completion", "completion_guided"), "sr": ("sr", "sr_fast", "sr_guided"),
              "error": ("error_head",)}  # the first is the task's default


@dataclass
class TrainConfig:
    """Training settings; defaults follow the SPEC (Adam, lr 1e-4, batch 4 / 8, loss weights)."""

    task: str = "completion"
    arch: str = ""                  # "": the task's network (completion / sr); or "sr_fast"
    data: str = "../shared/data"
    out: str = "runs/completion"
    steps: int = 20000
    batch: int = 0                  # 0: 4 for completion, 8 for sr
    lr: float = 1e-4
    lr_schedule: str = "constant"   # or "cosine" (to lr * lr_min_factor at the last step)
    lr_min_factor: float = 0.1
    crop: int = 0                   # 0: 256 for completion, 128 (high-res) for sr
    scale: int = 4
    w_valid: float = 1.0
    w_invalid: float = 6.0
    w_depth: float = 1.0            # super-resolution: weight of the depth channel in the loss
    loss_norm: str = "l2"           # "l2" (the SPEC's MSE), "l1" (robust; see docs/METHOD.md), or "rmse"
                                    # (guided networks: each sample's RMSE, averaged: the evaluation's measure)
    val_every: int = 500
    val_frames: int = 12
    ckpt_every: int = 100
    log_every: int = 10
    seed: int = 0
    threads: int = 0                # 0: PyTorch's default
    max_minutes: float = 0.0        # 0: no limit; else stop (and save) after this wall time
    ema: float = 0.0                # > 0: validate and save an exponential moving average of the weights (decay)
    grids: dict = field(default_factory=dict)  # completion_guided: {sampling step: probability}; {}: the pairs' default
    augment: bool = False           # completion_guided: border bands and colour jitter; sr_guided: colour jitter
    border: float = 0.0             # completion_guided: the probability of a border sample (GuidedCompletionPairs)
    sensor: float = 0.0             # completion_guided: the probability of data.sensor_jitter (range, quantisation, noise)
    colour_dropout: float = 0.0     # completion_guided: the probability that a sample's colour is a constant grey
    full_bands: float = 0.0         # completion_guided: the probability that a border sample has full-length bands
    upside_down: float = 0.0        # completion_guided: the probability that a sample is turned upside down
    val_upside_down: bool = False   # completion_guided: also report validation on the frames turned upside down
    zoom: float = 0.0               # completion_guided: the probability that a sample's frame is magnified 1.25-3.5x
    val_zoom: float = 0.0           # completion_guided: also report validation on the frames magnified this much
    holdout: str = ""               # completion_guided: a fold of data.COMPLETION_FOLDS neither trained nor validated on
    val_variants: list = field(default_factory=list)  # completion_guided: yardstick hole geometries added to validation
    corner_point: float = 0.0       # sr_guided: probability a corner-grid sample is every s-th pixel; 0: the mix (1/4)
    sr_grid: str = "both"           # sr_guided: the pixel grid trained and validated on: both, center or corner
    val_completion_scale: int = 1   # completion_guided: validate through the Repairer on every n-th pixel (realtime: 4)
    init: str = ""                  # a .safetensors file of the same architecture to start from (see init_from)
    completion: str = ""            # task error: the completion network (.safetensors) whose errors the head learns
    model: dict = field(default_factory=dict)

    def resolved(self) -> "TrainConfig":
        c = TrainConfig(**asdict(self))
        if c.task not in TASK_ARCHS:
            raise RgbdError(f"unknown training task {c.task!r}; use completion or sr")
        c.arch = c.arch or TASK_ARCHS[c.task][0]
        if c.arch not in TASK_ARCHS[c.task]:
            raise RgbdError(f"architecture {c.arch!r} does not do {c.task}; use one of {TASK_ARCHS[c.task]}")
        if c.grids and c.arch not in ("completion_guided", "error_head"):
            raise RgbdError(f"grids (sampling steps a training step) are for completion_guided, not {c.arch}; remove it")
        completion_like = ("completion_guided", "error_head")
        completion_only = ("border", "sensor", "colour_dropout", "full_bands", "upside_down", "val_upside_down",
                           "zoom", "val_zoom", "holdout", "val_variants")
        if any(getattr(c, k) for k in completion_only) and c.arch not in completion_like:
            raise RgbdError(f"{', '.join(completion_only[:-1])} and {completion_only[-1]} are for completion_guided, "
                            f"not {c.arch}; remove them")
        if c.task == "error" and not c.completion:
            raise RgbdError("task error needs the completion network whose errors it learns: set completion "
                            "to its .safetensors file")
        if c.full_bands and not c.border:
            raise RgbdError("full_bands applies to border samples: set border (their probability) above 0")
        for name in ("border", "sensor", "colour_dropout", "full_bands", "upside_down", "zoom"):
            if not 0.0 <= getattr(c, name) <= 1.0:
                raise RgbdError(f"{name} is a probability, got {getattr(c, name)}; give 0..1")
        if c.arch == "error_head" and (c.val_upside_down or c.val_zoom):
            raise RgbdError("val_upside_down and val_zoom score a completion network's validation; the error "
                            "head's validator has neither: remove them")
        if c.val_zoom and c.val_zoom <= 1.0:
            raise RgbdError(f"val_zoom is a magnification, got {c.val_zoom}; give more than 1 (e.g. 2), or 0 for none")
        if set(c.val_variants) - set(VALIDATION_VARIANTS):
            raise RgbdError(f"unknown val_variants {sorted(set(c.val_variants) - set(VALIDATION_VARIANTS))}; "
                            f"use {', '.join(VALIDATION_VARIANTS)}")
        if c.augment and c.arch not in ("completion_guided", "sr_guided", "error_head"):
            raise RgbdError(f"augment is for completion_guided and sr_guided, not {c.arch}; remove it")
        if c.corner_point and c.arch != "sr_guided":
            raise RgbdError(f"corner_point is for sr_guided, not {c.arch}; remove it")
        if c.sr_grid != "both" and c.arch != "sr_guided":
            raise RgbdError(f"sr_grid is for sr_guided, not {c.arch}; remove it")
        if c.val_completion_scale != 1 and c.arch != "completion_guided":
            raise RgbdError(f"val_completion_scale is for completion_guided, not {c.arch}; remove it")
        if c.val_completion_scale not in COMPLETION_STEPS:
            raise RgbdError(f"val_completion_scale must be 1, 2, 4 or 8, got {c.val_completion_scale}")
        if c.sr_grid not in SR_TRAIN_GRIDS:
            raise RgbdError(f"sr_grid must be both, center or corner, got {c.sr_grid!r}")
        if not 0.0 <= c.corner_point <= 1.0:
            raise RgbdError(f"corner_point is a probability, got {c.corner_point}; give 0..1")
        if c.loss_norm not in ("l1", "l2", "rmse"):
            raise RgbdError(f"unknown loss_norm {c.loss_norm!r}; use l1, l2 or rmse")
        if c.loss_norm == "rmse" and c.arch not in ("completion_guided", "sr_guided"):
            raise RgbdError(f"loss_norm rmse is for completion_guided and sr_guided, not {c.arch}; use l1 or l2")
        if c.batch <= 0:
            c.batch = 4 if c.task == "completion" else 8
        if c.crop <= 0:
            c.crop = 256 if c.task == "completion" else 128
        k = int(c.model.get("step", 1))
        if k > 1 and ({int(g) for g in c.grids or {1: 1}} != {1} or c.val_completion_scale != 1 or c.crop % k):
            raise RgbdError(f"a completion network with step {k} samples its own grid: train it on full "
                            f"resolution (grids {{1: 1.0}}, val_completion_scale 1) with a crop that is a multiple of {k}")
        if c.task == "sr" and c.arch != "sr_guided":  # GuidedSR serves every scale; validated at c.scale
            c.model = {"scale": c.scale, **c.model}
            c.scale = int(c.model["scale"])
        return c


def load_config(path: str | Path | None, **overrides) -> TrainConfig:
    """A :class:`TrainConfig` from a JSON file (unknown keys are an error), then ``overrides``."""
    values: dict = {}
    if path is not None:
        try:
            values = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RgbdError(f"{path}: cannot read the training config ({e}); give a JSON object") from None
    names = {f.name for f in fields(TrainConfig)}
    unknown = set(values) - names
    if unknown:
        raise RgbdError(f"{path}: unknown config keys {sorted(unknown)}; known: {sorted(names)}")
    values.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig(**values).resolved()


def init_from(model: torch.nn.Module, arch: str, path: str | Path) -> list[str]:
    """Start ``model`` from the weights file ``path`` (a network of the same architecture,
    possibly with fewer layers): every tensor in the file must exist in the model with the same
    shape; the model's parameters the file lacks start at zero, so that an added residual block
    (``x + act(conv(x))``, such as ``GuidedCompletion``'s ``mid`` blocks) starts as the identity
    and the network computes what the file's did. A ``GuidedSR`` may also gain input channels
    (base ``"joint_bilateral+bicubic"`` from a ``"joint_bilateral"`` file): the first layer's
    weights for them start at zero, so the network ignores them at first; so does a
    ``GuidedCompletion`` that reads the propagation fill beside the nearest (``fill``
    ``"nearest+propagation"``) from a nearest-fill file. A ``GuidedSR`` moved
    to another corrected base (the up-sampled depth its output is added to) has its last layer
    started at zero instead, so that it starts at its new base exactly. Blocks named by the
    model's ``init_kept`` prefixes (``GuidedSR``'s full-resolution ``fine`` blocks, whose last
    convolution starts at zero) keep the model's own initialisation. Returns the names started
    at zero, entirely or (``in0.weight``, ``inp.weight``) in part."""
    from .weights import read_metadata

    meta = read_metadata(path)
    if meta["arch"] != arch:
        raise RgbdError(f"{path}: holds a {meta['arch']} network, not {arch}; give weights of the same architecture")
    src, own = load_file(str(path)), model.state_dict()
    widened = []
    for name in ("in0.weight", "inp.weight"):  # GuidedSR's and GuidedCompletion's first layers
        w, mine = src.get(name), own.get(name)
        if (hasattr(model, "base") or hasattr(model, "fill")) and w is not None and mine is not None \
                and w.shape[0] == mine.shape[0] and w.shape[1] < mine.shape[1]:
            src[name] = torch.cat([w, w.new_zeros(w.shape[0], mine.shape[1] - w.shape[1], *w.shape[2:])], 1)
            widened.append(name)
    bad = [k for k, v in src.items() if k not in own or own[k].shape != v.shape]
    if bad:
        raise RgbdError(f"{path}: tensors {bad[:4]} do not fit this network's configuration; "
                        "the model may only add layers (or input channels) to the file's")
    if hasattr(model, "base") and corrected_base(model.base) != corrected_base(meta["arch_args"].get("base", "bicubic")):
        src = {k: v for k, v in src.items() if not k.startswith("out.")}
    # blocks whose last layer the model itself starts at zero keep their own initialisation (all
    # at zero, no gradient would reach them); the rest of what the file lacks starts at zero
    kept = tuple(getattr(model, "init_kept", ()))
    zeroed = [k for k in own if k not in src and not k.startswith(kept)]
    model.load_state_dict({**own, **{k: torch.zeros_like(own[k]) for k in zeroed}, **src})
    return widened + zeroed


def _lr_at(cfg: TrainConfig, step: int) -> float:
    if cfg.lr_schedule == "cosine":
        t = min(step / max(cfg.steps - 1, 1), 1.0)
        lo = cfg.lr * cfg.lr_min_factor
        return lo + 0.5 * (cfg.lr - lo) * (1 + math.cos(math.pi * t))
    return cfg.lr


def completion_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, w_valid: float,
                    w_invalid: float, norm: str = "l2") -> torch.Tensor:
    """``w_valid * L(valid) + w_invalid * L(hidden)`` on depth / DEPTH_SCALE_M, with L the mean
    squared (``l2``, the SPEC) or absolute (``l1``) error."""
    diff = (pred - target) / DEPTH_SCALE_M
    err = diff.abs() if norm == "l1" else diff**2
    known = target > 0
    valid = (mask > 0) & known
    hidden = (mask <= 0) & known
    lv = err[valid].mean() if valid.any() else err.sum() * 0
    lh = err[hidden].mean() if hidden.any() else err.sum() * 0
    return w_valid * lv + w_invalid * lh


def masked_loss(diff: torch.Tensor, weight: torch.Tensor, norm: str) -> torch.Tensor:
    """The error ``diff`` (B,1,H,W) over the pixels where ``weight`` (0/1) is set: the mean
    absolute (``l1``) or squared (``l2``) error over every such pixel of the batch, or (``rmse``)
    each sample's root mean squared error averaged over the samples that have such pixels, the
    per-frame RMSE the evaluation reports (squared error weighs the metres-off pixels as the
    measure does, and each sample counts once whatever its number of pixels)."""
    if norm == "rmse":
        n = weight.sum((1, 2, 3))
        mse = (diff**2 * weight).sum((1, 2, 3)) / n.clamp_min(1.0)
        has = n > 0
        return torch.sqrt(mse[has] + 1e-8).sum() / has.sum().clamp_min(1)  # + 1e-8 m^2: a finite gradient at 0
    err = diff.abs() if norm == "l1" else diff**2
    return (err * weight).sum() / weight.sum().clamp_min(1.0)


def sr_loss(pred: torch.Tensor, target: torch.Tensor, w_depth: float = 1.0, norm: str = "l2") -> torch.Tensor:
    """Mean error over the RGB-D channels (normalised form), the depth channel weighted by
    ``w_depth``. ``w_depth = 1`` with ``l2`` is the paper's plain MSE."""
    err = (pred - target).abs() if norm == "l1" else (pred - target) ** 2
    return (err[:, :3].sum(1) + w_depth * err[:, 3]).mean() / (3.0 + w_depth)


def _atomic_torch_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _ratio_table(per: dict[str, list[tuple[float, float]]], unit: str, ref: str) -> dict[str, float]:
    """Per source the mean of ours and of the reference method (``(ours, ref)`` pairs per frame),
    and ``ratio_to_<ref>``: the mean over sources of their ratio, the selection key."""
    res = {}
    for source, v in per.items():
        res[f"{source}_rmse_{unit}"] = float(np.mean([a for a, _ in v]))
        res[f"{source}_{ref}_{unit}"] = float(np.mean([b for _, b in v]))
    res[f"ratio_to_{ref}"] = float(np.mean([res[f"{s}_rmse_{unit}"] / res[f"{s}_{ref}_{unit}"] for s in per]))
    return res


class _GuidedValidator:
    """Validation of :class:`rgbd_repair.models.GuidedSR` on the held-out frames of
    :func:`rgbd_repair.data.guided_sr_frames` (NYU-v2, RGB-D-D, 7-Scenes): x4, even frames on the
    center grid with bicubic down-sampling (the literature's protocol), odd frames on the corner
    grid with every 4th pixel (ours); with ``grid`` ``center`` or ``corner``, every frame on that
    grid (a network for one grid). RMSE in cm over valid pixels after a 6-pixel crop; the
    selection key is the mean over sources of our RMSE divided by bicubic up-sampling's."""

    key = "ratio_to_bicubic"

    def __init__(self, frames, scale: int = 4, grid: str = "both", base: str = "bicubic") -> None:
        self.items, self.scale = [], scale
        for i, f in enumerate(frames):
            rgb, ref = f.load()
            h, w = min(rgb.shape[0], ref.shape[0]), min(rgb.shape[1], ref.shape[1])
            g = grid if grid != "both" else ("center" if i % 2 == 0 else "corner")
            method = SR_GRID_PROTOCOL[g]
            H, W = (h // scale) * scale, (w // scale) * scale
            rgb, ref = rgb[:H, :W], ref[:H, :W]
            x, mu, lr = guided_sr_example(rgb, ref, scale, method, g, base)
            bic = upsample(lr, scale, "bicubic", g)
            self.items.append((f.source, x[None], mu[None], ref, rmse_cm_cropped(bic, ref)))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        per: dict[str, list[tuple[float, float]]] = {}
        for source, x, mu, ref, bic in self.items:
            pred = model(x.to(device), mu.to(device))[0, 0].clamp_min(0).cpu().numpy()
            per.setdefault(source, []).append((rmse_cm_cropped(pred, ref), bic))
        model.train()
        return _ratio_table(per, "cm", "bicubic")


class CompletionValidator:
    """Validation of :class:`rgbd_repair.models.GuidedCompletion` on the held-out frames of
    :func:`rgbd_repair.data.completion_frames` (121 frames, 4 sources), whole frames, with
    fixed holes (seed 1) by the evaluation protocol (:func:`rgbd_repair.data.completion_holes`;
    frames without holes borrow a training sensor frame's hole map). Per source the mean
    per-frame RMSE on the hidden pixels, and OpenCV Telea's (the best fast classical fill); the
    selection key is the mean over sources of our RMSE divided by Telea's. ``completion_scale``
    > 1 scores the network as the Repairer runs it on every n-th pixel (``Repairer.complete``:
    the grid, its bilinear interpolation back, the depth floor), where a network meant for that
    grid is chosen. ``upside_down``: the same frames and holes turned upside down as well,
    reported beside the key (``upside_down_ratio_to_telea``), never in it; ``zoom`` > 0 likewise
    each frame's centre magnified that much (:func:`rgbd_repair.data.zoom_frame`: a narrow-field
    camera), its holes drawn on the magnified frame (``zoom_ratio_to_telea``)."""

    key = "ratio_to_telea"

    def __init__(self, frames, donors, seed: int = 1, completion_scale: int = 1, variants=(),
                 upside_down: bool = False, zoom: float = 0.0) -> None:
        self.completion_scale = completion_scale
        self.items = []
        for i, f in enumerate(frames):
            rgb, ref = f.load()
            cases = [(f.source, completion_holes(ref, np.random.default_rng([seed, i]), donors))]
            if upside_down:  # the same frame and holes turned upside down: reported apart, not in the key
                turned = (rgb[::-1], ref[::-1], cases[0][1][::-1])
                self._add(f"{f.source}{TURNED}", *turned)
            if zoom:  # the frame's centre magnified, its holes drawn there: reported apart, not in the key
                zrgb, zref = zoom_frame(rgb, ref, zoom)
                self._add(f"{f.source}{ZOOMED}", zrgb, zref,
                          completion_holes(zref, np.random.default_rng([seed, i, 9]), donors))
            if variants:  # the yardstick's hole geometries, each scored as a source of its own
                own = ref <= 0
                if own.mean() < OWN_HOLES_MIN:
                    own = fit_mask(donors[int(np.random.default_rng([seed, i, 99]).integers(len(donors)))], ref.shape)
                cases += [(f"{f.source}@{v}", variant_holes(v, own, np.random.default_rng([seed, i, 100 + k])) & (ref > 0))
                          for k, v in enumerate(variants)]
            for key, hidden in cases:
                self._add(key, rgb, ref, hidden)

    def _add(self, key, rgb, ref, hidden) -> None:
        """One validation case: the frame with ``hidden`` removed, its fills' inputs and Telea's scores."""
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        band = border_band(ref.shape)
        rgb, ref, hidden = (np.ascontiguousarray(a) for a in (rgb, ref, hidden))
        raw = np.where(hidden, 0, ref).astype(np.float32)
        telea = initial_fill(raw)
        self.items.append((key, t(raw)[None, None], t(raw > 0)[None, None], t(rgb).permute(2, 0, 1)[None],
                           t(initial_fill(raw, "nearest"))[None, None], ref, hidden,
                           _rmse(telea, ref, hidden), hidden & band, _rmse(telea, ref, hidden & band)))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        # a step net reads its grid's fill, a propagation net its own fill: the Repairer makes both
        if self.completion_scale > 1 or getattr(model, "step", 1) > 1 or getattr(model, "fill", "nearest") != "nearest":
            # a copy: the Repairer's runner re-lays the weights out in place for inference
            rep = Repairer(copy.deepcopy(model), device=str(device), completion_scale=self.completion_scale,
                           completion_reference=None)  # that grid whatever the frame's size
            res = self.score(lambda d, m, rgb, b: rep.complete(
                rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8), d[0, 0].numpy()).depth)
        else:
            res = self.score(lambda d, m, rgb, b: model(d.to(device), m.to(device), rgb.to(device), b.to(device))[0, 0]
                             .cpu().numpy())
        model.train()
        return res

    def score(self, fn) -> dict[str, float]:
        """The table for any completion ``fn(depth, mask, rgb, base) -> depth`` ((1,C,H,W) tensors
        in, ``base`` the nearest fill; an (H, W) array out), e.g. a :class:`rgbd_repair.Repairer`
        at another completion scale."""
        per: dict[str, list[tuple[float, float]]] = {}
        apart: dict[str, dict[str, list[tuple[float, float]]]] = {}  # suffix -> source -> scores
        border = []
        for source, d, m, rgb, base, ref, hidden, telea, edge, telea_edge in self.items:
            pred = fn(d, m, rgb, base)
            suffix = next((a for a in APART if source.endswith(a)), None)
            (apart.setdefault(suffix, {}) if suffix else per).setdefault(source, []).append(
                (_rmse(pred, ref, hidden), telea))
            if edge.sum() >= BORDER_MIN_PIXELS and not suffix:
                border.append((_rmse(pred, ref, edge), telea_edge))
        res = _ratio_table(per, "m", "telea")
        if border:  # hidden pixels near the image edge, over every frame and hole geometry
            res["border_ratio_to_telea"] = float(np.mean([a for a, _ in border]) / np.mean([b for _, b in border]))
        for suffix, scores in apart.items():  # the frames turned or magnified: beside the key, never in it
            up = _ratio_table(scores, "m", "telea")
            res.update({k: v for k, v in up.items() if k != "ratio_to_telea"})
            res[f"{suffix[1:]}_ratio_to_telea"] = up["ratio_to_telea"]
        return res


BORDER_MIN_PIXELS = 50  # a validation case enters the border score with at least this many hidden pixels there
TURNED = "@upside_down"  # the key suffix of CompletionValidator's frames turned upside down
ZOOMED = "@zoom"  # and of its frames magnified (data.zoom_frame)
APART = (TURNED, ZOOMED)  # the cases scored beside the key, never in it


def error_head_inputs(depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(nearest, distance)`` of a (B,1,H,W) depth batch: the nearest-valid-pixel fill and each
    pixel's distance to a measured one (:func:`rgbd_repair.baselines.nearest_fill_distance`)."""
    from .baselines import nearest_fill_distance

    pairs = [nearest_fill_distance(d[0].cpu().numpy()) for d in depth]
    near = torch.from_numpy(np.stack([a for a, _ in pairs]))[:, None].to(depth.device)
    dist = torch.from_numpy(np.stack([b for _, b in pairs]))[:, None].to(depth.device)
    return near, dist


def error_head_loss(head, frozen, b: dict[str, torch.Tensor]) -> torch.Tensor:
    """The error head's loss on a completion batch, on the hidden measured pixels, in the
    network's relative units (``0.1 mu``): the squared difference between its first two
    predictions and the absolute errors of the frozen network's fill and of the nearest fill
    (the mean of the absolute error is what a squared loss learns), plus the pinball loss of
    the last two at ``ERROR_QUANTILE`` (what it learns is that percentile)."""
    from .models import ERROR_QUANTILE, _mean_measured

    with torch.no_grad():
        fill = frozen(b["depth"], b["mask"], b["rgb"], b["base"])
        fill = torch.where(b["mask"] > 0, b["depth"], fill)
        near, dist = error_head_inputs(b["depth"])
        err = torch.cat([(fill - b["target"]).abs(), (near - b["target"]).abs()], 1)
        unit = 0.1 * _mean_measured(b["depth"], b["mask"])
    pred = head(b["rgb"], b["mask"], fill, near, dist)
    w = b["scored"].expand_as(err)
    mean = masked_loss((pred[:, :2] - err) / unit, w, "l2")
    q = (err - pred[:, 2:]) / unit  # > 0: the bound was too low
    pinball = (torch.maximum(ERROR_QUANTILE * q, (ERROR_QUANTILE - 1.0) * q) * w).sum() / w.sum().clamp_min(1.0)
    return mean + pinball


ERROR_BOUNDS_M = (0.01, 0.02, 0.05, 0.1, 0.2)  # the bounds the confidence's calibration is read at


def error_calibration(pred: np.ndarray, err: np.ndarray, bounds=ERROR_BOUNDS_M) -> dict[str, float]:
    """For each bound B (metres): ``kept_<cm>`` the fraction of fills whose predicted error is
    at most B, and ``within_<cm>`` the fraction of those whose true absolute error is at most B."""
    res = {}
    for bnd in bounds:
        kept = pred <= bnd
        cm = f"{100 * bnd:g}cm"
        res[f"kept_{cm}"] = float(kept.mean()) if pred.size else float("nan")
        res[f"within_{cm}"] = float((err[kept] <= bnd).mean()) if kept.any() else float("nan")
    return res


class ErrorValidator:
    """Validation of an :class:`rgbd_repair.models.ErrorHead` on guided completion's validation
    frames (the holes of :class:`CompletionValidator`, and ``variants``), the frozen network's
    fill computed once: ``error_rel_mae`` (the key) the mean over cases of the mean absolute
    difference between predicted and true error over the mean true error, on the hidden pixels;
    the calibration (:func:`error_calibration`) of the 90 % bound over every hidden pixel; and ``fallback_ratio``,
    the mean over cases of the hidden-pixel RMSE when each pixel takes the fill (network's or
    nearest) of lower predicted error, over the network's."""

    key = "error_rel_mae"

    def __init__(self, frames, donors, frozen, seed: int = 1, variants=()) -> None:
        base = CompletionValidator(frames, donors, seed=seed, variants=variants)
        rep = Repairer(copy.deepcopy(frozen), completion_reference=None)  # the fill as the Repairer makes it
        self.items = []
        for key, d, m, rgb, _, ref, hidden, *_ in base.items:
            img = rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8)
            fill = torch.from_numpy(rep.complete(img, d[0, 0].numpy()).depth)[None, None]
            near, dist = error_head_inputs(d)
            self.items.append((key, rgb, m, fill, near, dist, ref, hidden))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        rel, ratio, preds, errs = [], [], [], []
        for key, rgb, m, fill, near, dist, ref, hidden in self.items:
            p = model(rgb.to(device), m.to(device), fill.to(device), near.to(device), dist.to(device))[0].cpu().numpy()
            f, n = fill[0, 0].numpy(), near[0, 0].numpy()
            e = np.abs(f - ref)[hidden]
            if not e.size:
                continue
            rel.append(float(np.mean(np.abs(p[0][hidden] - e)) / max(np.mean(e), 1e-6)))
            chosen = np.where(p[1] < p[0], n, f)
            ratio.append(_rmse(chosen, ref, hidden) / max(_rmse(f, ref, hidden), 1e-9))
            preds.append(p[2][hidden])
            errs.append(e)
        model.train()
        res = {"error_rel_mae": float(np.mean(rel)), "fallback_ratio": float(np.mean(ratio))}
        res.update(error_calibration(np.concatenate(preds), np.concatenate(errs)))  # of the 90 % bound
        return res


def _rmse(pred: np.ndarray, ref: np.ndarray, region: np.ndarray) -> float:
    return float(np.sqrt(np.mean((pred[region] - ref[region]) ** 2))) if region.any() else float("nan")


def grad_norms(model: torch.nn.Module) -> dict[str, float]:
    """The gradient norm of every weight tensor (biases and norms left out), for the log."""
    return {n: float(p.grad.norm()) for n, p in model.named_parameters()
            if p.grad is not None and p.ndim > 1}


class _Validator:
    """Fixed validation frames (held out from training) with fixed holes / down-sampling."""

    def __init__(self, cfg: TrainConfig, frames, bank) -> None:
        self.cfg = cfg
        self.items = []
        gen = HoleGenerator(bank)
        for i, f in enumerate(frames[: cfg.val_frames]):
            rgb, ref = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
            if cfg.task == "completion":
                hidden = gen(ref, rgb, np.random.default_rng([cfg.seed + 1, i]))
                self.items.append((rgb, ref, hidden))
            else:
                s = cfg.scale
                h, w = (ref.shape[0] // s) * s, (ref.shape[1] // s) * s
                self.items.append((rgb[:h, :w], ref[:h, :w], None))
        self.baseline = self._bilinear() if cfg.task == "sr" else None

    def _bilinear(self) -> float:
        s = self.cfg.scale
        return float(np.mean([rmse_cm_cropped(upsample(ref[::s, ::s], s, "bilinear"), ref) for _, ref, _ in self.items]))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        out: dict[str, list[float]] = {}
        for rgb, ref, hidden in self.items:
            if self.cfg.task == "completion":
                d_np = np.where(hidden, 0, ref).astype(np.float32)
                mask = torch.from_numpy((~hidden).astype(np.float32))[None, None].to(device)
                base = torch.from_numpy(initial_fill(d_np))[None, None].to(device)
                pred = model(torch.from_numpy(d_np)[None, None].to(device), mask, base)[0, 0].cpu().numpy()
                e = depth_errors(pred, ref, hidden)
                for k in ("rmse", "mae", "rel", "delta1"):
                    out.setdefault(f"hidden_{k}", []).append(e[k])
            else:
                s = self.cfg.scale
                rgb_lr, ref_lr = downsample(rgb, s), downsample(ref, s)
                lr = np.concatenate([rgb_lr.astype(np.float32), ref_lr[:, :, None]], 2)
                x = torch.from_numpy(lr).permute(2, 0, 1)[None].to(device)
                base = torch.from_numpy(sr_base(rgb_lr, ref_lr, s, rgb)).permute(2, 0, 1)[None].to(device)
                y = model(to_rgbd(x[:, :3], x[:, 3:]), to_rgbd(base[:, :3], base[:, 3:]))
                pred = from_rgbd(y)[1][0, 0].cpu().numpy()
                out.setdefault("rmse_cm", []).append(rmse_cm_cropped(pred, ref))
        model.train()
        res = {k: float(np.mean(v)) for k, v in out.items()}
        if self.baseline is not None:
            res["bilinear_rmse_cm"] = self.baseline
        return res

    @property
    def key(self) -> str:
        return "hidden_rmse" if self.cfg.task == "completion" else "rmse_cm"


def _write_log(path: Path, row: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(row) + "\n")


def _truncate_log(path: Path, step: int) -> None:
    if not path.exists():
        return
    rows = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
    path.write_text("".join(r + "\n" for r in rows))


def save_weights(model: torch.nn.Module, path: Path, cfg: TrainConfig, step: int, metrics: dict) -> None:
    """Weights as safetensors, with the architecture, its arguments, step and metrics as metadata."""
    meta = {"arch": cfg.arch or TASK_ARCHS[cfg.task][0], "arch_args": json.dumps(cfg.model), "step": str(step),
            "metrics": json.dumps(metrics), "config": json.dumps(asdict(cfg))}
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_suffix(".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    os.replace(tmp, path)


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True, return_model: bool = False, frames=None):
    """Run (or resume) training as configured; returns the last validation metrics (or, with
    ``return_model``, the trained module). ``frames``: ``(train frames by source, validation
    frames)`` in place of the shared data's (guided completion; :func:`adapt`)."""
    cfg = cfg.resolved()
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0"))) if torch.cuda.is_available() else torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if cfg.batch % world:
        raise RgbdError(f"batch {cfg.batch} must be divisible by the number of processes {world}")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    run = Path(cfg.out)
    ckpt_path, log_path = run / "checkpoint.pt", run / "log.jsonl"
    if rank == 0:
        run.mkdir(parents=True, exist_ok=True)
        if not resume and ckpt_path.exists():
            raise RgbdError(f"{run}: already holds a run; pass --resume to continue it or choose another --out")

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.arch, **cfg.model).to(device)
    if cfg.init and not resume:  # a resumed run has its weights in the checkpoint
        zeroed = init_from(model, cfg.arch, cfg.init)
        if rank == 0:
            print(f"started from {cfg.init}; at zero: {', '.join(zeroed) or 'none'}", flush=True)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    # the averaged weights are what is validated and saved; the model keeps training
    ema = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema), use_buffers=True) if cfg.ema > 0 else None
    start, elapsed, best = 0, 0.0, float("inf")
    if resume:
        if not ckpt_path.exists():
            raise RgbdError(f"{ckpt_path}: nothing to resume; start without --resume")
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        was = ck.get("config", {})
        if (was.get("arch"), was.get("model")) not in ((None, None), (cfg.arch, cfg.model)):
            raise RgbdError(f"{ckpt_path}: a {was.get('arch')} run with model {was.get('model')}, not the configured "
                            f"{cfg.arch} {cfg.model}; resume with the run's own config (omit --config)")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        start, elapsed, best = ck["step"], ck["elapsed_s"], ck.get("best", float("inf"))
        if ema is not None and "ema" in ck:
            ema.load_state_dict(ck["ema"])
        elif ema is not None:  # a run that had no average yet: it starts at the resumed weights
            ema.update_parameters(model)
        if rank == 0:
            _truncate_log(log_path, start)
    if rank == 0:  # the configuration the run starts or goes on with (written once a resumed checkpoint matches it)
        (run / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
    scored = ema.module if ema is not None else model  # the network validated and saved
    ddp = DistributedDataParallel(model) if world > 1 else model

    guided = cfg.arch == "sr_guided"
    frozen = None
    if cfg.arch == "error_head":
        from .weights import load_module

        frozen = load_module(cfg.completion, device=str(device))
        for p in frozen.parameters():
            p.requires_grad_(False)
        by_source, val_frames = completion_frames(cfg.data, cfg.holdout)
        stores = {s: FrameStore(fs, progress and rank == 0) for s, fs in by_source.items()}
        donors = completion_donors(stores)
        pairs = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, cfg.crop, seed=cfg.seed,
                                      augment=cfg.augment, fill_step=int(getattr(frozen, "step", 1)), fill=frozen.fill,
                                      border=cfg.border, sensor=cfg.sensor, colour_dropout=cfg.colour_dropout,
                                      full_bands=cfg.full_bands, upside_down=cfg.upside_down, zoom=cfg.zoom,
                                      grids=cfg.grids or {1: 1.0})
        validator = ErrorValidator(val_frames, donors, frozen, variants=tuple(cfg.val_variants)) if rank == 0 else None
    elif cfg.arch == "completion_guided":
        by_source, val_frames = frames or completion_frames(cfg.data, cfg.holdout)
        stores = {s: FrameStore(fs, progress and rank == 0) for s, fs in by_source.items()}
        donors = completion_donors(stores)
        grids = {"grids": cfg.grids} if cfg.grids else {}  # else the pairs' default
        pairs = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, cfg.crop, seed=cfg.seed,
                                      augment=cfg.augment, fill_step=int(cfg.model.get("step", 1)), fill=model.fill,
                                      border=cfg.border, sensor=cfg.sensor, colour_dropout=cfg.colour_dropout,
                                      full_bands=cfg.full_bands, upside_down=cfg.upside_down, zoom=cfg.zoom, **grids)
        validator = CompletionValidator(val_frames, donors, completion_scale=cfg.val_completion_scale,
                                        variants=tuple(cfg.val_variants), upside_down=cfg.val_upside_down,
                                        zoom=cfg.val_zoom) \
            if rank == 0 else None
    elif guided:
        by_source, val_frames = guided_sr_frames(cfg.data)
        stores = {s: FrameStore(fs, progress and rank == 0) for s, fs in by_source.items()}
        pairs = GuidedSRPairs(stores, cfg.crop, seed=cfg.seed, corner_point=cfg.corner_point, grid=cfg.sr_grid,
                              base=model.base, jitter=cfg.augment)
        validator = _GuidedValidator(val_frames, cfg.scale, cfg.sr_grid, model.base) if rank == 0 else None
    else:
        train_frames, val_frames = training_frames(cfg.data)
        bank = hole_bank(cfg.data) if cfg.task == "completion" else []
        if cfg.task == "completion":
            pairs = CompletionPairs(train_frames, HoleGenerator(bank), (cfg.crop, cfg.crop), cfg.seed)
        else:
            pairs = SRPairs(train_frames, cfg.scale, (cfg.crop, cfg.crop), seed=cfg.seed)
        validator = _Validator(cfg, val_frames, bank) if rank == 0 else None

    stop = {"now": False}
    old = signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True)) if rank == 0 else None

    def save(step: int) -> None:
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                 "elapsed_s": elapsed, "best": best, "config": asdict(cfg)}
        if ema is not None:
            state["ema"] = ema.state_dict()
        _atomic_torch_save(state, ckpt_path)

    bar = None
    if rank == 0 and progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=start, desc=f"train {cfg.task}", unit="step", mininterval=2.0,
                   dynamic_ncols=True)
    last_val: dict = {}
    if rank == 0 and start == 0:  # the untrained (residual) network is a candidate too
        last_val = validator(scored, device)
        _write_log(log_path, {"kind": "val", "step": 0, "elapsed_s": 0.0, **last_val})
        best = last_val[validator.key]
        save_weights(scored, run / "best.safetensors", cfg, 0, last_val)
    t_window, n_window, data_s = time.time(), 0, 0.0
    t_prev = time.time()
    step = start
    model.train()
    while step < cfg.steps:
        lr = _lr_at(cfg, step)
        for g in opt.param_groups:
            g["lr"] = lr
        t_data = time.perf_counter()
        if cfg.arch in ("completion_guided", "error_head"):
            g = pairs.grid(step)
            n = pairs.batch_at(g, cfg.batch)
            first = step * cfg.batch * pairs.MAX_BATCH_FACTOR
            ids = list(range(first, first + n))[rank::world]
            samples = [pairs.sample(i, g) for i in ids]
        else:
            n = cfg.batch
            ids = list(range(step * cfg.batch, (step + 1) * cfg.batch))[rank::world]
            samples = [pairs.sample(i) for i in ids]
        b = {k: v.to(device) for k, v in collate(samples).items()}
        data_s += time.perf_counter() - t_data
        if cfg.arch == "completion_guided":
            # the error on the hidden, measured pixels in metres (loss_norm: L1 in v3-v8, each
            # sample's RMSE from v9; METHOD 13, 18):
            # divided by 10 m as for the paper network, the gradients reaching the 1/16 stage at
            # the start (~1e-9) are below Adam's epsilon and those layers barely move
            diff = ddp(b["depth"], b["mask"], b["rgb"], b["base"]) - b["target"]
            loss = masked_loss(diff, b["scored"], cfg.loss_norm)
        elif cfg.arch == "error_head":
            loss = error_head_loss(ddp, frozen, b)
        elif guided:
            diff = (ddp(b["x"], b["mu"]) - b["target"]) / DEPTH_SCALE_M
            loss = masked_loss(diff, b["valid"], cfg.loss_norm)
        elif cfg.task == "completion":
            pred = ddp(b["depth"], b["mask"], b["base"])
            loss = completion_loss(pred, b["target"], b["mask"], cfg.w_valid, cfg.w_invalid, cfg.loss_norm)
        else:
            pred = ddp(to_rgbd(b["lr"][:, :3], b["lr"][:, 3:]), to_rgbd(b["base"][:, :3], b["base"][:, 3:]))
            loss = sr_loss(pred, to_rgbd(b["hr"][:, :3], b["hr"][:, 3:]), cfg.w_depth, cfg.loss_norm)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if ema is not None:
            ema.update_parameters(model)
        step += 1
        now = time.time()
        elapsed += now - t_prev
        t_prev = now
        n_window += n
        out_of_time = cfg.max_minutes > 0 and elapsed >= cfg.max_minutes * 60
        if rank == 0:
            sps = n_window / max(now - t_window, 1e-9)
            if bar is not None:
                bar.set_postfix(loss=f"{loss.item():.5f}", samples_s=f"{sps:.1f}", refresh=False)
                bar.update(1)
            if step % cfg.log_every == 0:
                window = max(now - t_window, 1e-9)
                _write_log(log_path, {"kind": "train", "step": step, "loss": loss.item(), "lr": lr,
                                      "samples_per_s": sps, "elapsed_s": elapsed,
                                      "data_fraction": data_s / window, "grad_norms": grad_norms(model)})
                t_window, n_window, data_s = now, 0, 0.0
            if step % cfg.val_every == 0 or step == cfg.steps:
                last_val = validator(scored, device)
                _write_log(log_path, {"kind": "val", "step": step, "elapsed_s": elapsed, **last_val})
                if last_val[validator.key] < best:
                    best = last_val[validator.key]
                    save_weights(scored, run / "best.safetensors", cfg, step, last_val)
            if step % cfg.ckpt_every == 0 or step == cfg.steps or stop["now"] or out_of_time:
                save(step)
            if stop["now"] or out_of_time:
                break
        if world > 1:
            flag = torch.tensor([1.0 if (rank == 0 and (stop["now"] or out_of_time)) else 0.0], device=device)
            dist.broadcast(flag, 0)
            if flag.item() > 0:
                break
    if rank == 0 and step == cfg.steps:  # the last weights, beside the best ones
        save_weights(scored, run / "final.safetensors", cfg, step, last_val)
    if bar is not None:
        bar.close()
    if old is not None:
        signal.signal(signal.SIGTERM, old)
    if world > 1:
        dist.barrier()
    return model if return_model else last_val


ADAPT_STEPS = 400  # the default fine-tuning length of :func:`adapt` (4-5 min of `default` on 2 cores)
ADAPT_MIN_FRAMES = 8  # at least this many frames: every 8th is held out to choose the step


def bound_samples(rep: Repairer, validator: CompletionValidator):
    """For each case of ``validator`` (its items), ``(key, |error|, bound)`` of every hidden pixel
    that ``rep`` (with an error head and ``confidence``) fills: the true absolute error of its fill
    and the head's 90 % bound as ``rep`` calibrates it, what the bound calibration is fitted on."""
    for key, d, _, rgb, _, ref, hidden, *_ in validator.items:
        res = rep.complete(rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8), d[0, 0].numpy())
        h = hidden & res.filled
        yield key, np.abs(res.depth[h] - ref[h]), res.error_bound[h]


def _adapted_bound_calibration(completion: Path, head: Path, frames, donors, settings: dict) -> dict:
    """The error head's bound calibrated for an adapted network on ``frames`` (held out from its
    adaptation): the validator's holes (the SPEC protocol, the yardstick's border and bands
    geometries) in the camera's raw frames, the head's bound and the true error of every hidden
    pixel the adapted network fills; the knots, and the calibration at 5 cm before and after."""
    from .repairer import apply_bound_calibration, fit_bound_calibration
    from .weights import load_module

    keep = {k: v for k, v in settings.items() if k not in ("bound_calibration", "confidence", "max_error", "fallback")}
    rep = Repairer(load_module(completion), error_head=load_module(head), confidence=True, **keep)
    samples = list(bound_samples(rep, CompletionValidator(frames, donors, seed=1, variants=("border", "bands"))))
    e, b = (np.concatenate([x[i] for x in samples]) for i in (1, 2))
    knots = fit_bound_calibration(e, b)
    out = {"pixels": int(e.size), "knots": knots}
    for tag, x in (("before", b), ("after", apply_bound_calibration(b, knots) if len(knots[0]) > 1 else b)):
        kept = x <= 0.05
        out[f"5cm_{tag}"] = {"kept": float(kept.mean()), "within": float((e[kept] <= 0.05).mean()) if kept.any() else None}
    return out


def adapt(weights: str, frames: list, out: str | Path, steps: int = ADAPT_STEPS, lr: float = 1e-4,
          threads: int = 0, progress: bool = True) -> dict:
    """Fine-tune a weight set's completion network on a camera's own ``frames`` (index
    :class:`rgbd_repair.io.Frame` s or :class:`rgbd_repair.data.MemoryFrame` s), without ground
    truth (docs/METHOD.md, departure 30): the frames' measured pixels under the evaluation
    protocol's grown holes are hidden and scored, as training treats every sensor frame, with the
    network's own recipe (its file's training config: crop, batch, border samples, augmentation),
    ``steps`` Adam steps from its weights (lr ``lr`` cosine to a tenth). Every 8th frame is held
    out; the weights of the step with the lowest hidden-pixel RMSE on them (against OpenCV
    Telea's, at step 0 and four times during the run) are kept. Writes ``out``: a weight folder for
    ``Repairer.from_pretrained`` / ``--weights`` (``completion.safetensors``, the set's other
    networks, its refiner and settings in ``settings.json``) and ``adapted.json`` (what was done
    and measured). A set with an error head keeps it (it reads the fill, not the network), its
    90 % bound calibrated afresh on the held-out frames' hidden pixels against the adapted
    network's fills (:func:`rgbd_repair.repairer.fit_bound_calibration`, key ``"*"``: this
    camera), so ``--max-error`` and ``--save-confidence`` work on the folder. The work lies in
    ``<out>.partial`` until it is done, so ``out`` is never half-written."""
    import shutil

    from .data import OWN_HOLES_MIN
    from .weights import folder_modules, get_weight_set, parse_sr_key, read_metadata

    out = Path(out)
    if out.exists():
        raise RgbdError(f"{out}: already exists; choose another --out or remove it")
    if len(frames) < ADAPT_MIN_FRAMES:
        raise RgbdError(f"adapt needs at least {ADAPT_MIN_FRAMES} frames of the camera (got {len(frames)}); give more")
    p = Path(weights)
    # the set's completion file, and its super-resolution files (name -> path), copied beside the adapted one
    if p.suffix == ".safetensors" or p.is_dir():
        roles, settings, given = folder_modules(p)
        completion = [f for f, keys in roles.items() if "completion" in keys]
        if not completion:
            raise RgbdError(f"{p}: no GuidedCompletion network (.safetensors) to adapt")
        source = completion[-1]  # the one Repairer.from_pretrained runs
        others = {f.name: f for f, keys in roles.items() if any(parse_sr_key(k) for k in keys)}
        head = next((f for f, keys in roles.items() if "error_head" in keys), None)
        refiner = given or {}
        label = str(p)
    else:
        ws = get_weight_set(weights)
        if "completion" not in ws.files:
            raise RgbdError(f"weights {weights} have no completion network to adapt")
        source = ws.files["completion"].path
        others = {wf.path.name: wf.path for k, wf in ws.files.items() if k.startswith("sr_x")}
        head = ws.files["error_head"].path if "error_head" in ws.files else None
        refiner, settings = dict(ws.refiner), dict(ws.settings)
        label = f"{ws.name} v{ws.version}"
    meta = read_metadata(source)
    if meta["arch"] != "completion_guided":
        raise RgbdError(f"{source}: a {meta['arch']} network; adapt fine-tunes a GuidedCompletion (the default and "
                        "realtime sets)")
    # the error head's settings: its bound is calibrated below for this camera; without a head none apply
    for k in ("bound_calibration", "camera_kind") if head else ("bound_calibration", "confidence", "max_error",
                                                                 "camera_kind", "fallback"):
        settings.pop(k, None)
    known = {f.name for f in fields(TrainConfig)}
    recipe = {k: v for k, v in (meta.get("config") or {}).items() if k in known}

    held, used = frames[::8], [f for i, f in enumerate(frames) if i % 8]
    if len(held) < 2:
        held, used = frames[:2], frames[2:]
    depths = {f.key: f.load()[1] for f in frames}
    missing = {k: float((d <= 0).mean()) for k, d in depths.items()}
    donors = sensor_hole_maps(depths.values())
    if not donors:
        lo, hi = HOLE_BANK_MISSING
        raise RgbdError("adapt learns from the camera's own holes: give frames as the camera took them, some of them "
                        f"missing {lo:.0%}-{hi:.0%} of their depth (these miss "
                        f"{min(missing.values()):.1%}-{max(missing.values()):.1%})")
    side = min(min(d.shape) for d in depths.values())
    crop = min(int(recipe.get("crop") or 384), side // 16 * 16)
    if crop < 64:
        raise RgbdError(f"frames of {side} pixels are too small to adapt on (at least 64)")
    work = Path(f"{out}.partial")
    if work.exists():
        shutil.rmtree(work)
    run = work / "run"
    cfg = TrainConfig(**{**recipe, "task": "completion", "arch": "completion_guided", "init": str(source),
                         "model": meta["arch_args"],
                         "steps": steps, "lr": lr, "lr_schedule": "cosine", "lr_min_factor": 0.1, "ema": 0.0,
                         "val_every": max(steps // 4, 1), "ckpt_every": max(steps // 4, 1), "log_every": 10,
                         "threads": threads, "max_minutes": 0.0, "holdout": "", "crop": crop,
                         "val_upside_down": False, "val_zoom": 0.0, "out": str(run)})
    train(cfg, progress=progress, frames=({"adapt": used}, held))
    vals = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    vals = [v for v in vals if v.get("kind") == "val"]
    best = min(vals, key=lambda v: v["ratio_to_telea"])
    shutil.copyfile(run / "best.safetensors", work / "completion.safetensors")
    for name, path in others.items():
        shutil.copyfile(path, work / name)
    calibration = None
    if head:
        shutil.copyfile(head, work / "error_head.safetensors")
        calibration = _adapted_bound_calibration(work / "completion.safetensors", head, held, donors, settings)
        if len(calibration["knots"][0]) > 1:
            settings["bound_calibration"] = {"*": calibration["knots"]}
    (work / "settings.json").write_text(json.dumps({**settings, **({"refiner": refiner} if refiner else {})}, indent=2) + "\n")
    own = float(np.mean([missing[f.key] >= OWN_HOLES_MIN for f in held]))
    summary = {"adapted_from": label, "file": str(source), "frames": len(used), "held_out": len(held),
               "held_out_with_own_holes": own, "steps": steps, "lr": lr, "crop": crop, "best_step": best["step"],
               "held_out_ratio_to_telea": {"before": vals[0]["ratio_to_telea"], "after": best["ratio_to_telea"]},
               "error_head": calibration,
               "frames_used": [f.key for f in used], "frames_held_out": [f.key for f in held]}
    (work / "adapted.json").write_text(json.dumps(summary, indent=2) + "\n")
    shutil.rmtree(run)
    os.replace(work, out)
    return summary
