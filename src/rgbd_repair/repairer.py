"""The repair cascade on NumPy frames: completion -> refinement -> super-resolution.

>>> from rgbd_repair import Repairer
>>> rep = Repairer.from_pretrained("default")
>>> out = rep.repair(rgb, depth)          # rgb uint8 HxWx3, depth float32 metres, 0 = missing
>>> out.depth, out.rgb, out.filled        # metres, uint8 colour, pixels that were estimated

Measured pixels are kept exactly unless ``keep_measured=False`` (the raw network output).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .baselines import initial_fill, sr_base
from .errors import RgbdError
from .export import ort_session
from .models import Refiner, from_rgbd, to_rgbd
from .sampling import downsample, upsample

__all__ = ["RepairResult", "Repairer"]

# Frames above this many pixels are refused with a message rather than risking the memory of
# a small robot computer (the completion network holds about 1.5 kB of activations a pixel).
MAX_PIXELS = 8_000_000


@dataclass
class RepairResult:
    """``depth`` float32 metres (0 = still missing), ``rgb`` uint8 at the output resolution,
    ``filled`` bool: pixels that were missing in the input and now hold an estimate (for
    super-resolution: output pixels whose nearest input pixel was missing). ``scale`` is the
    output / input size ratio; ``timings_ms`` the time of each stage."""

    depth: np.ndarray
    rgb: np.ndarray
    filled: np.ndarray
    scale: int = 1
    timings_ms: dict[str, float] = field(default_factory=dict)


class _TorchRunner:
    def __init__(self, module: nn.Module, device: str) -> None:
        self.module = module.to(device).eval()
        self.device = device

    def __call__(self, *arrays: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            out = self.module(*(torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in arrays))
        return out.cpu().numpy()


class _OrtRunner:
    def __init__(self, kind: str, module: nn.Module) -> None:
        self.session = ort_session(kind, module)
        self.names = [i.name for i in self.session.get_inputs()]

    def __call__(self, *arrays: np.ndarray) -> np.ndarray:
        return self.session.run(None, {n: np.ascontiguousarray(a, dtype=np.float32) for n, a in zip(self.names, arrays)})[0]


def _check_frame(rgb: np.ndarray | None, depth: np.ndarray, what: str = "depth") -> None:
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        raise RgbdError(f"{what} must be a 2-D float32 array (H, W) in metres, got {getattr(depth, 'shape', type(depth))}")
    if depth.dtype != np.float32:
        raise RgbdError(f"{what} must be float32 metres, got {depth.dtype}; read files with rgbd_repair.io.read_depth")
    if not np.all(np.isfinite(depth)) or (depth < 0).any():
        raise RgbdError(f"{what} holds NaN, infinite or negative values; mark missing pixels with 0")
    if not (depth > 0).any():
        raise RgbdError(f"{what} has no valid pixel (all 0 = missing); nothing to repair from")
    if depth.size > MAX_PIXELS:
        raise RgbdError(f"{what} is {depth.shape[1]}x{depth.shape[0]}, over the {MAX_PIXELS // 10**6} MP limit; "
                        "downscale the frame or process it in crops")
    if rgb is not None:
        if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise RgbdError(f"rgb must be uint8 HxWx3, got {getattr(rgb, 'dtype', type(rgb))} {getattr(rgb, 'shape', '')}")


def _filled_hr(filled_lr: np.ndarray, scale: int) -> np.ndarray:
    """Output pixels whose nearest input pixel was missing."""
    return upsample(filled_lr.astype(np.float32), scale, "nearest") > 0.5


def _nchw(a: np.ndarray) -> np.ndarray:
    a = a.astype(np.float32)
    return a[None, None] if a.ndim == 2 else a.transpose(2, 0, 1)[None]


class Repairer:
    """Runs the three modules on NumPy frames with the torch or onnxruntime backend.

    ``completion_scale`` s > 1 (the ``realtime`` weights use 4) runs the completion network on
    every s-th pixel of each axis (the sampling grid of :mod:`rgbd_repair.sampling`) with its
    initial fill computed there too, and interpolates the estimate bilinearly back to full size:
    s*s times less arithmetic. Measured pixels are still kept at full resolution, and the
    refiner then restores colour edges in the filled regions. A weight set's registry entry
    carries this setting and the refiner's (``settings``, ``refiner``)."""

    def __init__(self, completion: nn.Module | None = None, sr: dict[int, nn.Module] | None = None,
                 refiner: nn.Module | None = None, backend: str = "torch", device: str = "cpu",
                 name: str = "custom", completion_scale: int = 1) -> None:
        if backend not in ("torch", "onnxruntime"):
            raise RgbdError(f"unknown backend {backend!r}; use torch or onnxruntime")
        if completion_scale not in (1, 2, 4, 8):
            raise RgbdError(f"completion_scale must be 1, 2, 4 or 8, got {completion_scale}")
        self.completion_scale = completion_scale
        if backend == "onnxruntime" and device != "cpu":
            raise RgbdError("the onnxruntime backend runs on the CPU here; use backend='torch' for a GPU")
        self.name, self.backend, self.device = name, backend, device
        self.modules = {"completion": completion, "refiner": refiner or Refiner()}
        self.modules.update({f"sr_x{s}": m for s, m in (sr or {}).items()})
        self._runners: dict[str, object] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_pretrained(cls, name_or_path: str | Path = "default", backend: str = "torch", device: str = "cpu") -> "Repairer":
        """Load a shipped weight set by name, a single ``.safetensors`` file, or a folder of them
        (``completion.safetensors``, ``sr_x4.safetensors`` ...). Nothing is downloaded."""
        from .weights import get_weight_set, load_module, read_metadata

        p = Path(name_or_path)
        mods: dict[str, nn.Module] = {}
        refiner, settings = None, {}
        if p.suffix == ".safetensors" or p.is_dir():
            files = sorted(p.glob("*.safetensors")) if p.is_dir() else [p]
            if not files:
                raise RgbdError(f"{p}: no .safetensors files in this folder")
            for f in files:
                meta = read_metadata(f)
                key = "completion" if meta["arch"] == "completion" else f"sr_x{meta['arch_args'].get('scale', 4)}"
                mods[key] = load_module(f, device=device)
            label = str(p)
        else:
            ws = get_weight_set(str(name_or_path))
            for key, wf in ws.files.items():
                mods[key] = load_module(wf.path, wf.sha256, device=device)
            refiner, settings = Refiner(**ws.refiner), ws.settings
            label = f"{ws.name} v{ws.version}"
        sr = {int(k[4:]): m for k, m in mods.items() if k.startswith("sr_x")}
        return cls(mods.get("completion"), sr, refiner, backend=backend, device=device, name=label, **settings)

    @property
    def scales(self) -> list[int]:
        return sorted(int(k[4:]) for k, m in self.modules.items() if k.startswith("sr_x") and m is not None)

    def _runner(self, key: str):
        if key not in self._runners:
            module = self.modules.get(key)
            if module is None:
                what = "completion" if key == "completion" else f"super-resolution x{key[4:]}"
                have = ", ".join(f"x{s}" for s in self.scales) or "none"
                raise RgbdError(f"weights {self.name} have no {what} network (super-resolution scales: {have})")
            kind = "sr" if key.startswith("sr_x") else key
            # The refiner has no weights and runs in PyTorch under both backends: exported, its
            # in-place accumulations into shifted slices become slice-update nodes that
            # onnxruntime ran 20 times slower (250 ms against 12 ms, 640x480, window 5).
            ort = self.backend == "onnxruntime" and key != "refiner"
            self._runners[key] = _OrtRunner(kind, module) if ort else _TorchRunner(module, self.device)
        return self._runners[key]

    # ------------------------------------------------------------------ stages
    def _complete(self, depth: np.ndarray, keep_measured: bool) -> tuple[np.ndarray, np.ndarray]:
        mask = depth > 0
        if mask.all():
            return depth.copy(), np.zeros_like(mask)
        s = self.completion_scale
        if s > 1 and not (depth[::s, ::s] > 0).any():
            s = 1  # the coarse grid holds no measured pixel: complete at full resolution
        grid = depth[::s, ::s]
        gm = grid > 0
        pred = self._runner("completion")(_nchw(grid * gm), _nchw(gm), _nchw(initial_fill(grid)))[0, 0]
        if s > 1:
            pred = upsample(np.where(gm, grid, pred), s, "bilinear")[: depth.shape[0], : depth.shape[1]]
        floor = 0.9 * float(depth[mask].min())  # a filled pixel is never closer than the nearest measured one * 0.9
        pred = np.maximum(pred, floor).astype(np.float32)
        out = np.where(mask, depth, pred) if keep_measured else pred
        return out.astype(np.float32), ~mask

    def _refine(self, rgb: np.ndarray, depth: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
        out = self._runner("refiner")(_nchw(depth), _nchw(rgb))[0, 0].astype(np.float32)
        return np.where(keep, depth, out) if keep is not None else out

    def complete(self, rgb: np.ndarray, depth: np.ndarray, keep_measured: bool = True) -> RepairResult:
        """Fill the holes (depth == 0). ``rgb`` is passed through (the network uses depth only)."""
        _check_frame(rgb, depth)
        self._same_size(rgb, depth)
        t = time.perf_counter()
        out, filled = self._complete(depth, keep_measured)
        return RepairResult(out, rgb.copy(), filled, 1, {"complete": 1e3 * (time.perf_counter() - t)})

    def refine(self, rgb: np.ndarray, depth: np.ndarray, keep_measured: bool = True) -> RepairResult:
        """Colour-guided joint bilateral refinement; small holes with valid neighbours get filled."""
        _check_frame(rgb, depth)
        self._same_size(rgb, depth)
        t = time.perf_counter()
        mask = depth > 0
        out = self._refine(rgb, depth, mask if keep_measured else None)
        return RepairResult(out, rgb.copy(), (~mask) & (out > 0), 1, {"refine": 1e3 * (time.perf_counter() - t)})

    def upsample(self, rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int | None = None,
                 keep_measured: bool = True) -> RepairResult:
        """Guided super-resolution: ``rgb_hr`` at the target size, ``depth_lr`` ``scale`` times smaller.
        Holes in ``depth_lr`` are completed first. With ``keep_measured`` every measured
        low-resolution pixel ``(i, j)`` appears unchanged at ``(i*scale, j*scale)``."""
        _check_frame(rgb_hr, depth_lr, "depth_lr")
        h, w = depth_lr.shape
        if scale is None:
            scale = rgb_hr.shape[0] // max(h, 1)
        if rgb_hr.shape[:2] != (h * scale, w * scale):
            raise RgbdError(f"for x{scale} the colour image must be {w * scale}x{h * scale} (depth is {w}x{h}), "
                            f"got {rgb_hr.shape[1]}x{rgb_hr.shape[0]}; check --scale")
        t = time.perf_counter()
        measured = depth_lr > 0
        filled_lr = np.zeros_like(measured)
        if not measured.all():
            depth_lr, filled_lr = self._complete(depth_lr, True)
        t1 = time.perf_counter()
        rgb_lr = downsample(rgb_hr, scale, "nearest")
        depth, rgb_out = self._sr(rgb_lr, depth_lr, scale, rgb_hr, measured if keep_measured else None)
        return RepairResult(depth, rgb_out, _filled_hr(filled_lr, scale), scale,
                            {"complete": 1e3 * (t1 - t), "upsample": 1e3 * (time.perf_counter() - t1)})

    def _sr(self, rgb_lr: np.ndarray, depth_lr: np.ndarray, scale: int, rgb_hr: np.ndarray | None,
            keep: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Super-resolve; returns (depth metres, uint8 colour) at ``scale`` times the size. Pixels of
        ``depth_lr`` marked in ``keep`` reappear unchanged at ``(i*scale, j*scale)``; the colour is
        ``rgb_hr`` where given, else the network's."""
        runner = self._runner(f"sr_x{scale}")
        x = to_rgbd(torch.from_numpy(_nchw(rgb_lr)), torch.from_numpy(_nchw(depth_lr))).numpy()
        b = torch.from_numpy(_nchw(sr_base(rgb_lr, depth_lr, scale, rgb_hr)))
        rgb_out, depth = from_rgbd(torch.from_numpy(runner(x, to_rgbd(b[:, :3], b[:, 3:]).numpy())))
        depth = np.maximum(depth[0, 0].numpy(), 0.0).astype(np.float32)
        if keep is not None:
            depth[::scale, ::scale][keep] = depth_lr[keep]
        if rgb_hr is None:
            rgb_hr = np.clip(np.rint(rgb_out[0].permute(1, 2, 0).numpy()), 0, 255).astype(np.uint8)
        return depth, rgb_hr.copy()

    def repair(self, rgb: np.ndarray, depth: np.ndarray, scale: int = 1, keep_measured: bool = True) -> RepairResult:
        """All three stages: complete, refine, and (``scale`` > 1) super-resolve.

        ``rgb`` may be at the depth's size (the output colour then comes from the network) or
        already ``scale`` times larger (it is then used as the output colour)."""
        _check_frame(rgb, depth)
        h, w = depth.shape
        rgb_hr = None
        if scale > 1 and rgb.shape[:2] == (h * scale, w * scale):
            rgb_hr, rgb = rgb, downsample(rgb, scale, "nearest")
        self._same_size(rgb, depth)
        times = {}
        t = time.perf_counter()
        mask = depth > 0
        completed, filled = self._complete(depth, keep_measured)
        times["complete"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        refined = self._refine(rgb, completed, mask if keep_measured else None)
        refined = np.where(refined > 0, refined, completed)
        times["refine"] = 1e3 * (time.perf_counter() - t)
        if scale == 1:
            return RepairResult(refined, rgb.copy(), filled, 1, times)
        t = time.perf_counter()
        depth_hr, rgb_out = self._sr(rgb, refined, scale, rgb_hr, mask if keep_measured else None)
        times["upsample"] = 1e3 * (time.perf_counter() - t)
        return RepairResult(depth_hr, rgb_out, _filled_hr(filled, scale), scale, times)

    @staticmethod
    def _same_size(rgb: np.ndarray, depth: np.ndarray) -> None:
        from .io import check_pair

        check_pair(rgb, depth)
