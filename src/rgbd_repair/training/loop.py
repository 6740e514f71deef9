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

import json
import os
import signal
import time
from dataclasses import asdict
from pathlib import Path

import torch
import torch.distributed as dist
from safetensors.torch import save_file
from torch.nn.parallel import DistributedDataParallel
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm

from ..core.errors import RgbdError
from ..data.holes import HoleGenerator
from ..data.pairs import (
    CompletionPairs,
    GuidedCompletionPairs,
    GuidedSRPairs,
    SRPairs,
    collate,
)
from ..data.sources import (
    FrameStore,
    completion_donors,
    completion_frames,
    guided_sr_frames,
    hole_bank,
    training_frames,
)
from ..nn.common import DEPTH_SCALE_M, to_rgbd
from ..nn.factory import build_model
from ..nn.weights import load_module
from .config import TASK_ARCHS, TrainConfig, _lr_at, init_from
from .losses import completion_loss, error_head_loss, masked_loss, sr_loss
from .mixing import MixPairs, MixValidator, mix_networks, mixer_loss
from .validators import (
    CompletionValidator,
    ErrorValidator,
    _GuidedValidator,
    _Validator,
)


def _atomic_torch_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def grad_norms(model: torch.nn.Module) -> dict[str, float]:
    """The gradient norm of every weight tensor (biases and norms left out), for the log."""
    return {n: float(p.grad.norm()) for n, p in model.named_parameters()
            if p.grad is not None and p.ndim > 1}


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
    frames)`` in place of the shared data's (guided completion and the mixer; :func:`adapt`)."""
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
        if rank == 0 and progress:
            print(f"started from {cfg.init}" + (f"; layers new in this architecture, started at zero: "
                                                f"{', '.join(zeroed)}" if zeroed else ""), flush=True)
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
    elif cfg.arch == "mixer":
        nets = mix_networks(cfg.networks, str(device))
        by_source, val_frames = frames or completion_frames(cfg.data, cfg.holdout)
        stores = {s: FrameStore(fs, progress and rank == 0) for s, fs in by_source.items()}
        donors = completion_donors(stores)
        geometry = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, cfg.crop, seed=cfg.seed,
                                         augment=cfg.augment, border=cfg.border, sensor=cfg.sensor,
                                         colour_dropout=cfg.colour_dropout, full_bands=cfg.full_bands,
                                         upside_down=cfg.upside_down, zoom=cfg.zoom, grids={1: 1.0})
        pairs = MixPairs(geometry, nets, model.step, cfg.seed)
        # a camera's own held-out frames (adapt) are few: every one of them validates
        validator = MixValidator(val_frames, donors, nets, model.step, variants=tuple(cfg.val_variants),
                                 every=1 if frames else 4) if rank == 0 else None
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
        if cfg.arch in ("completion_guided", "error_head", "mixer"):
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
        elif cfg.arch == "mixer":
            loss = mixer_loss(ddp, b, cfg.choice_weight)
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
