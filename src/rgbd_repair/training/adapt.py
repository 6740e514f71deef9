"""A completion network fine-tuned on a camera's own raw frames (no ground truth)."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import fields
from pathlib import Path

import numpy as np

from ..core.errors import RgbdError
from ..data.sources import HOLE_BANK_MISSING, OWN_HOLES_MIN, sensor_hole_maps
from ..nn.weights import (
    folder_modules,
    get_weight_set,
    parse_sr_key,
    read_metadata,
)
from ..pipeline.calibration import apply_bound_calibration, fit_bound_calibration
from ..pipeline.repairer import Repairer
from .config import TrainConfig
from .loop import train
from .validators import CompletionValidator

ADAPT_STEPS = 400  # the default fine-tuning length of :func:`adapt` (4-5 min of `default` on 2 cores)


ADAPT_MIN_FRAMES = 8
CALIBRATION_MIN_FRAMES = 8  # held-out frames needed to calibrate the bound afresh (adapt on 64 or more)  # at least this many frames: every 8th is held out to choose the step


def bound_samples(rep: Repairer, validator: CompletionValidator):
    """For each case of ``validator`` (its items), ``(key, |error|, bound)`` of every hidden pixel
    that ``rep`` (with an error head and ``confidence``) fills: the true absolute error of its fill
    and the head's 90 % bound as ``rep`` calibrates it, what the bound calibration is fitted on."""
    for key, d, _, rgb, _, ref, hidden, *_ in validator.items:
        res = rep.complete(rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8), d[0, 0].numpy())
        h = hidden & res.filled
        yield key, np.abs(res.depth[h] - ref[h]), res.error_bound[h]


def _adapted_bound_calibration(folder: Path, frames, donors) -> dict:
    """The bound of the error head or mixer of the adapted weight ``folder`` calibrated on
    ``frames`` (held out from its adaptation): the validator's holes (the SPEC protocol, the
    yardstick's border and bands geometries) in the camera's raw frames, the 90 % bound and the
    true error of every hidden pixel the adapted networks fill; the knots, and the calibration at 5
    cm before and after."""

    rep = Repairer.from_pretrained(folder, confidence=True, bound_calibration=None, max_error=None, camera_kind=None,
                                   fallback=False)
    samples = list(bound_samples(rep, CompletionValidator(frames, donors, seed=1, variants=("border", "bands"))))
    e, b = (np.concatenate([x[i] for x in samples]) for i in (1, 2))
    knots = fit_bound_calibration(e, b)
    out = {"pixels": int(e.size), "knots": knots}
    for tag, x in (("before", b), ("after", apply_bound_calibration(b, knots) if len(knots[0]) > 1 else b)):
        kept = x <= 0.05
        out[f"5cm_{tag}"] = {"kept": float(kept.mean()), "within": float((e[kept] <= 0.05).mean()) if kept.any() else None}
    return out


def _adapt_mixer(mixer: Path, work: Path, used: list, held: list, steps: int, lr: float, crop: int, threads: int,
                 progress: bool) -> dict:
    """Fine-tune ``mixer`` on the camera's ``used`` frames filled by the adapted network
    (``work/completion.safetensors``), its recipe's crop and batch, the step of the lowest
    held-out ratio kept as ``work/mixer.safetensors``; what was measured."""
    meta = read_metadata(mixer)
    known = {f.name for f in fields(TrainConfig)}
    recipe = {k: v for k, v in (meta.get("config") or {}).items() if k in known}
    run = work / "mix_run"
    cfg = TrainConfig(**{**recipe, "task": "mix", "arch": "mixer", "init": str(mixer), "model": meta["arch_args"],
                         "networks": [{"weights": str(work / "completion.safetensors"), "name": "adapted"}],
                         "steps": steps, "lr": lr, "lr_schedule": "cosine", "lr_min_factor": 0.1, "ema": 0.0,
                         "val_every": max(steps // 4, 1), "ckpt_every": max(steps // 4, 1), "log_every": 10,
                         "threads": threads, "max_minutes": 0.0, "holdout": "", "crop": crop, "out": str(run)})
    train(cfg, progress=progress, frames=({"adapt": used}, held))
    vals = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    vals = [v for v in vals if v.get("kind") == "val"]
    best = min(vals, key=lambda v: v["ratio_to_telea"])
    shutil.copyfile(run / "best.safetensors", work / "mixer.safetensors")
    shutil.rmtree(run)
    return {"steps": steps, "best_step": best["step"], "held_out_ratio_to_telea": {
        "before": vals[0]["ratio_to_telea"], "after": best["ratio_to_telea"], "network": best["adapted_network_ratio"]}}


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
    and measured). A set with a fill mixer has it fine-tuned too, ``steps // 2`` steps on the
    adapted network's fills of the same frames (its own recipe; the held-out step kept as for the
    network). A set with an error head keeps it (it reads the fill, not the network); either's
    90 % bound is calibrated afresh on the held-out frames' hidden pixels against the adapted
    network's fills (:func:`rgbd_repair.pipeline.calibration.fit_bound_calibration`, key ``"*"``: this
    camera), so ``--max-error`` and ``--save-confidence`` work on the folder. The work lies in
    ``<out>.partial`` until it is done, so ``out`` is never half-written."""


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
        mixer = next((f for f, keys in roles.items() if "mixer" in keys), None)
        refiner = given or {}
        label = str(p)
    else:
        ws = get_weight_set(weights)
        if "completion" not in ws.files:
            raise RgbdError(f"weights {weights} have no completion network to adapt")
        source = ws.files["completion"].path
        others = {wf.path.name: wf.path for k, wf in ws.files.items() if k.startswith("sr_x")}
        head = ws.files["error_head"].path if "error_head" in ws.files else None
        mixer = ws.files["mixer"].path if "mixer" in ws.files else None
        refiner, settings = dict(ws.refiner), dict(ws.settings)
        label = f"{ws.name} v{ws.version}"
    meta = read_metadata(source)
    if meta["arch"] != "completion_guided":
        raise RgbdError(f"{source}: a {meta['arch']} network; adapt fine-tunes a GuidedCompletion (the default and "
                        "realtime sets)")
    # the error head's (or mixer's) settings: its bound is calibrated below for this camera; without either none apply
    judge = head or mixer
    if mixer:
        settings.pop("fallback", None)  # the mixer weighs the nearest-like fills itself
    starting_calibration = settings.get("bound_calibration")
    for k in ("bound_calibration", "camera_kind") if judge else ("bound_calibration", "confidence", "max_error",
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
    mixed = None
    if mixer:  # the mixer fine-tuned on the adapted network's fills of the same frames
        mixed = _adapt_mixer(Path(mixer), work, used, held, max(steps // 2, 1), lr, crop, threads, progress)
    if head and not mixer:
        shutil.copyfile(head, work / "error_head.safetensors")
    (work / "settings.json").write_text(json.dumps(settings) + "\n")  # for the calibration's Repairer
    calibration = None
    if judge:
        calibration = _adapted_bound_calibration(work, held, donors)
        reason = None
        if best["step"] == 0:
            reason = "the network is the one it started from"
        elif len(held) < CALIBRATION_MIN_FRAMES:
            reason = (f"{len(held)} held-out frames are too few to calibrate on (at least {CALIBRATION_MIN_FRAMES}: "
                      f"adapt on {8 * CALIBRATION_MIN_FRAMES} frames or more)")
        elif len(calibration["knots"][0]) <= 1 or not calibration["5cm_after"]["kept"]:
            reason = "a bound fitted on the held-out frames would keep no fill at 5 cm"
        if reason is None:
            settings["bound_calibration"] = {"*": calibration["knots"]}
        else:  # the starting set's calibration (per camera kind) stays
            calibration["kept_starting"] = reason
            if starting_calibration:
                settings["bound_calibration"] = starting_calibration
    (work / "settings.json").write_text(json.dumps({**settings, **({"refiner": refiner} if refiner else {})}, indent=2) + "\n")
    own = float(np.mean([missing[f.key] >= OWN_HOLES_MIN for f in held]))
    summary = {"adapted_from": label, "file": str(source), "frames": len(used), "held_out": len(held),
               "held_out_with_own_holes": own, "steps": steps, "lr": lr, "crop": crop, "best_step": best["step"],
               "held_out_ratio_to_telea": {"before": vals[0]["ratio_to_telea"], "after": best["ratio_to_telea"]},
               "error_head": calibration, "mixer": mixed,
               "frames_used": [f.key for f in used], "frames_held_out": [f.key for f in held]}
    (work / "adapted.json").write_text(json.dumps(summary, indent=2) + "\n")
    shutil.rmtree(run)
    os.replace(work, out)
    return summary
