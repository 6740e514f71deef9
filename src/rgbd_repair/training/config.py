"""The training configuration, its JSON file and warm starts."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
from safetensors.torch import load_file

from ..core.errors import RgbdError
from ..data.holes import VALIDATION_VARIANTS
from ..data.sources import SR_TRAIN_GRIDS
from ..nn.super_resolution import corrected_base
from ..nn.weights import read_metadata
from ..pipeline.stages import COMPLETION_STEPS

TASK_ARCHS = {"completion": ("completion", "completion_guided"), "sr": ("sr", "sr_fast", "sr_guided"),
              "error": ("error_head",), "mix": ("mixer",)}  # the first is the task's default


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
    networks: list = field(default_factory=list)  # task mix: [{"weights": FILE, "share": p, "holdout": FOLD}, ...]
    choice_weight: float = 0.0      # task mix: the choice loss's weight (training.mixing.mixer_loss; 0: none)
    model: dict = field(default_factory=dict)

    def resolved(self) -> "TrainConfig":
        c = TrainConfig(**asdict(self))
        if c.task not in TASK_ARCHS:
            raise RgbdError(f"unknown training task {c.task!r}; use completion, sr, error or mix")
        c.arch = c.arch or TASK_ARCHS[c.task][0]
        if c.arch not in TASK_ARCHS[c.task]:
            raise RgbdError(f"architecture {c.arch!r} does not do {c.task}; use one of {TASK_ARCHS[c.task]}")
        if c.grids and c.arch not in ("completion_guided", "error_head", "mixer"):
            raise RgbdError(f"grids (sampling steps a training step) are for completion_guided, not {c.arch}; remove it")
        completion_like = ("completion_guided", "error_head", "mixer")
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
        if c.arch in ("error_head", "mixer") and (c.val_upside_down or c.val_zoom):
            raise RgbdError("val_upside_down and val_zoom score a completion network's validation; the error "
                            "head's and the mixer's validators have neither: remove them")
        if c.task == "mix" and not c.networks:
            raise RgbdError("task mix needs the completion networks whose fills it mixes: set networks to a list of "
                            "{\"weights\": FILE, \"share\": p, \"holdout\": FOLD}")
        if c.choice_weight and c.task != "mix":
            raise RgbdError(f"choice_weight weighs a mixer's choice loss (task mix), not task {c.task}; remove it")
        if c.networks and c.task != "mix":
            raise RgbdError(f"networks are the fills a mixer learns to mix (task mix), not task {c.task}; remove them")
        if c.arch == "mixer" and {int(g) for g in c.grids or {1: 1}} != {1}:
            raise RgbdError("the mixer trains on full-resolution crops: grids {1: 1.0} or none")
        if c.val_zoom and c.val_zoom <= 1.0:
            raise RgbdError(f"val_zoom is a magnification, got {c.val_zoom}; give more than 1 (e.g. 2), or 0 for none")
        if set(c.val_variants) - set(VALIDATION_VARIANTS):
            raise RgbdError(f"unknown val_variants {sorted(set(c.val_variants) - set(VALIDATION_VARIANTS))}; "
                            f"use {', '.join(VALIDATION_VARIANTS)}")
        if c.augment and c.arch not in ("completion_guided", "sr_guided", "error_head", "mixer"):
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
