"""The repair cascade on NumPy frames: complete -> keep measured -> refine -> super-resolve.

Each network is called through one interface (:mod:`rgbd_repair.pipeline.stages`): a completion network
takes the full-resolution frame and returns its fill, a super-resolution network the low
resolution and returns the up-sampled depth; which grid a network runs on, its trunk, its
inputs, its mirrored average and its tiles are its own business there. This module orchestrates:
it checks the frames, keeps the measured pixels, and runs the stages in order.

>>> from rgbd_repair import Repairer
>>> rep = Repairer.from_pretrained("default")
>>> out = rep.repair(rgb, depth)          # rgb uint8 HxWx3, depth float32 metres, 0 = missing
>>> out.depth, out.rgb, out.filled        # metres, uint8 colour, pixels that were estimated

Measured pixels are kept exactly unless ``keep_measured=False`` (the raw network output).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from ..core.errors import RgbdError
from ..core.sampling import check_grid, downsample, upsample
from ..io.images import check_pair
from ..nn.completion import Refiner
from ..nn.export import ort_session
from ..nn.super_resolution import GuidedSR
from ..nn.weights import (
    folder_modules,
    get_weight_set,
    load_module,
    parse_sr_key,
    sr_key,
)
from .calibration import apply_bound_calibration
from .stages import (
    COMPLETION_REFERENCE,
    COMPLETION_STEPS,
    Completion,
    SuperResolution,
    nchw,
)

# Frames above this many pixels (input, or output of super-resolution) are refused with a
# message rather than risking the memory of a small robot computer (the completion network holds
# about 1.5 kB of activations a pixel; super-resolution runs in tiles, see SR_TILE).
MAX_PIXELS = 8_000_000


# Super-resolution output is computed in tiles of this many pixels a side (plus SR_OVERLAP on
# each side, discarded), so that its memory does not grow with the frame.
SR_TILE = 768


SR_OVERLAP = 48


MIN_OVERLAP_LR = 16  # low-resolution pixels of context at least (the paper network sees 13 a side)


@dataclass
class RepairResult:
    """``depth`` float32 metres (0 = still missing), ``rgb`` uint8 at the output resolution,
    ``filled`` bool: pixels that were missing in the input and now hold an estimate (for
    super-resolution: output pixels whose nearest input pixel was missing). ``measured`` bool:
    output pixels that hold a measured input value unchanged (None: none do). ``scale`` is the
    output / input size ratio; ``timings_ms`` the time of each stage. ``error`` float32 metres
    at the output resolution: the expected absolute error of each filled pixel's completion (0
    at the other pixels), where the weights have an error head and it ran (``confidence``);
    None otherwise. ``max_error`` drops the fills whose 90 % error bound (the error head's 90th
    percentile) is above it: they are 0 in ``depth`` and not ``filled``. ``error_bound``: that
    90 % bound of each fill (metres, the same layout as ``error``)."""

    depth: np.ndarray
    rgb: np.ndarray
    filled: np.ndarray
    scale: int = 1
    timings_ms: dict[str, float] = field(default_factory=dict)
    measured: np.ndarray | None = None
    error: np.ndarray | None = None
    error_bound: np.ndarray | None = None


class _TorchRunner:
    def __init__(self, module: nn.Module, device: str) -> None:
        # channels-last convolution weights: oneDNN then keeps the activations in its own layout
        # instead of re-ordering them at every layer (the shipped networks at 640x480: 15-36 %
        # faster here, outputs within 2e-6 m; docs/RESULTS.md). The module is converted in place.
        self.module = module.to(device).eval().to(memory_format=torch.channels_last)
        self.device = device

    def __call__(self, *arrays: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            out = self.module(*(torch.from_numpy(np.ascontiguousarray(a)).to(self.device) for a in arrays))
        return out.cpu().contiguous().numpy()


class _OrtRunner:
    def __init__(self, kind: str, module: nn.Module) -> None:
        self.session = ort_session(kind, module)
        self.names = [i.name for i in self.session.get_inputs()]

    def __call__(self, *arrays: np.ndarray) -> np.ndarray:
        return self.session.run(None, {n: np.ascontiguousarray(a, dtype=np.float32) for n, a in zip(self.names, arrays)})[0]


def _check_size(depth: np.ndarray, what: str, scale: int) -> None:
    """The size limit applies to what is allocated: the output of x``scale``."""
    if depth.size * scale * scale > MAX_PIXELS:
        out = f" (x{scale}: {depth.shape[1] * scale}x{depth.shape[0] * scale} output)" if scale > 1 else ""
        raise RgbdError(f"{what} is {depth.shape[1]}x{depth.shape[0]}{out}, over the {MAX_PIXELS // 10**6} MP limit; "
                        "downscale the frame, use a smaller --scale, or process it in crops")


def _check_frame(rgb: np.ndarray | None, depth: np.ndarray, what: str = "depth", scale: int = 1) -> None:
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        raise RgbdError(f"{what} must be a 2-D float32 array (H, W) in metres, got {getattr(depth, 'shape', type(depth))}")
    if depth.dtype != np.float32:
        raise RgbdError(f"{what} must be float32 metres, got {depth.dtype}; read files with rgbd_repair.io.read_depth")
    if not np.all(np.isfinite(depth)) or (depth < 0).any():
        raise RgbdError(f"{what} holds NaN, infinite or negative values; mark missing pixels with 0")
    if not (depth > 0).any():
        raise RgbdError(f"{what} has no valid pixel (all 0 = missing); nothing to repair from")
    _check_size(depth, what, scale)
    if rgb is not None:
        if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise RgbdError(f"rgb must be uint8 HxWx3, got {getattr(rgb, 'dtype', type(rgb))} {getattr(rgb, 'shape', '')}")


def _filled_hr(filled_lr: np.ndarray, scale: int, grid: str) -> np.ndarray:
    """Output pixels whose nearest input pixel was missing."""
    return upsample(filled_lr.astype(np.float32), scale, "nearest", grid) > 0.5


def fit_colour(rgb_hr: np.ndarray, h: int, w: int, scale: int) -> np.ndarray:
    """The guide colour for x``scale`` of an ``h`` x ``w`` depth: exactly ``scale*h`` x
    ``scale*w``. A colour image up to ``scale - 1`` pixels larger or smaller in each axis (a
    frame whose size is not a multiple of the scale, down-sampled with rounding either way) is
    cropped at the bottom/right or extended there by edge replication."""
    H, W = h * scale, w * scale
    if abs(rgb_hr.shape[0] - H) >= scale or abs(rgb_hr.shape[1] - W) >= scale:
        raise RgbdError(f"for x{scale} the colour image must be {W}x{H} (depth is {w}x{h}; up to {scale - 1} pixels "
                        f"more or less in each axis are accepted), got {rgb_hr.shape[1]}x{rgb_hr.shape[0]}; check --scale")
    out = rgb_hr[:H, :W]
    if out.shape[:2] != (H, W):
        out = np.pad(out, ((0, H - out.shape[0]), (0, W - out.shape[1]), (0, 0)), mode="edge")
    return np.ascontiguousarray(out)


def drop_outliers(depth: np.ndarray, max_size: int | None = None, max_jump: float = 0.05) -> np.ndarray:
    """Isolated readings (sensor speckle, flying pixels): connected groups of at most
    ``max_size`` measured pixels (default 0.02 % of the frame, at least 4) whose depth differs
    by more than ``max_jump`` (relative) from every measured neighbour around them. Returns the
    boolean mask of such pixels. OpenCV's ``filterSpeckles`` on log-depth does the grouping."""

    valid = depth > 0
    if not valid.any():
        return np.zeros_like(valid)
    size = max(4, int(2e-4 * depth.size)) if max_size is None else int(max_size)
    logd = np.zeros(depth.shape, np.int16)
    logd[valid] = np.clip(np.rint(1000.0 * np.log(np.maximum(depth[valid], 1e-3) / 1e-3)), 1, 32767).astype(np.int16)
    cleaned = logd.copy()
    cv2.filterSpeckles(cleaned, 0, size, int(round(1000.0 * np.log1p(max_jump))))
    return valid & (cleaned == 0)


_NO_ERROR_HEAD = ("a confidence, the nearest-fill fallback and max_error need weights with an error head or a "
                  "fill mixer (--weights default); these weights have neither")


def _check_max_error(max_error: float, has_error_head: bool) -> None:
    if not has_error_head:
        raise RgbdError(_NO_ERROR_HEAD)
    if not max_error > 0:
        raise RgbdError(f"max_error is a bound in metres > 0, got {max_error}")


class Repairer:
    """Runs the three modules on NumPy frames with the torch or onnxruntime backend.

    ``completion_scale`` s > 1 (the ``realtime`` weights use 4) runs the completion network on
    every s-th pixel of each axis (the sampling grid of :mod:`rgbd_repair.core.sampling`) with its
    initial fill computed there too, and interpolates the estimate bilinearly back to full size:
    s*s times less arithmetic. s is the step for a frame of ``completion_reference``'s size
    (640x480) or larger; a smaller frame is completed on a finer grid (:func:`completion_step`:
    every 2nd pixel of a 320x240 frame at s = 4), ``completion_reference=None`` keeps s.
    Measured pixels are still kept at full resolution, and the refiner then restores colour
    edges in the filled regions. A :class:`rgbd_repair.nn.completion.GuidedCompletion` with ``step``
    > 1 (``realtime`` from v12, ``default`` from v14) samples that grid itself: it takes the full-resolution frame,
    sees every pixel of each block and returns full resolution; ``completion_scale`` is 1 with
    it, and a smaller frame, whose grid is finer, is completed by its trunk alone on that grid.
    ``flip_average=True`` also runs the completion network on the left-right mirrored frame and
    averages the two estimates
    (twice the network's time). ``sr_flip_average=True`` does the same for a GuidedSR on
    center-grid input (the corner grid is not symmetric under a mirror: every s-th pixel from
    the left is not every s-th from the right). A weight set's registry entry carries these
    settings and the refiner's (``settings``, ``refiner``).

    ``outliers="drop"`` removes isolated measured readings before completion
    (:func:`drop_outliers`: specks of a few pixels far from every neighbour, such as the near
    readings at a Kinect v2 frame's edge) and fills them like holes; the default ``"keep"``
    never touches a measured pixel. ``progress=True`` shows a bar over the tiles of a large
    super-resolution output.

    Latency does not depend on content: the Repairer makes PyTorch flush denormal floats to
    zero (``torch.set_flush_denormal``, process-wide) and its onnxruntime sessions treat them as
    zero; a noisy frame once ran 35 times slower without.

    ``sr`` holds the super-resolution network of each scale; ``sr_corner`` optional networks
    for corner-grid (every s-th pixel) input of a scale, where the one in ``sr`` then serves
    the center grid only.

    ``bound_calibration`` maps the error head's 90 % bound (``error_bound``, and what
    ``max_error`` compares) per camera kind (:class:`rgbd_repair.core.cameras.Camera` ``kind``:
    structured_light, stereo, tof): ``{kind: [bounds, calibrated bounds]}``, knots fitted on
    validation frames (tools/calibrate_bounds.py; the weight set's ``settings``), chosen by
    ``camera_kind``; the key ``"*"`` serves every kind (an adapted folder's calibration, fitted on
    the camera it was adapted to); otherwise the head's own bound for a kind not in it."""

    def __init__(self, completion: nn.Module | None = None, sr: dict[int, nn.Module] | None = None,
                 refiner: nn.Module | None = None, backend: str = "torch", device: str = "cpu",
                 name: str = "custom", completion_scale: int = 1, outliers: str = "keep",
                 progress: bool = False, flip_average: bool = False,
                 sr_corner: dict[int, nn.Module] | None = None,
                 completion_reference: tuple[int, int] | None = COMPLETION_REFERENCE,
                 sr_flip_average: bool = False, error_head: nn.Module | None = None,
                 confidence: bool | None = None, fallback: bool = False, max_error: float | None = None,
                 bound_calibration: dict[str, list] | None = None, camera_kind: str | None = None,
                 mixer: nn.Module | None = None, mix: bool = True) -> None:
        torch.set_flush_denormal(True)
        self.bound_calibration = {}
        for kind, knots in (bound_calibration or {}).items():  # checked once; the kind is chosen per use
            b, g = (np.asarray(k, np.float64) for k in knots)
            if b.ndim != 1 or b.shape != g.shape or len(b) < 2 or np.any(np.diff(b) <= 0) or np.any(np.diff(g) < 0) \
                    or b[0] < 0 or not g[-1] > 0:
                raise RgbdError(f"bound_calibration[{kind!r}] must be two lists [bounds, calibrated bounds]: "
                                "increasing bounds from 0, non-decreasing calibrated values")
            self.bound_calibration[kind] = (b, g)
        self.camera_kind = camera_kind
        self.mix = bool(mix) and mixer is not None
        judge = error_head is not None or self.mix  # a network that gives each fill its expected error
        self.confidence = judge if confidence is None else bool(confidence)
        if self.confidence and not judge:
            raise RgbdError(_NO_ERROR_HEAD)
        if fallback and self.mix:
            raise RgbdError("fallback picks the nearest fill where the error head expects it better; a fill mixer "
                            "already weighs the classical fills at every pixel: pass mix=False to use the fallback")
        if fallback and error_head is None:
            raise RgbdError(_NO_ERROR_HEAD)
        if max_error is not None:
            _check_max_error(max_error, judge)
        self.fallback, self.max_error = bool(fallback), max_error
        self.confidence = self.confidence or self.fallback or max_error is not None
        if outliers not in ("keep", "drop"):
            raise RgbdError(f"outliers must be 'keep' or 'drop', got {outliers!r}")
        self.outliers, self.progress = outliers, progress
        if backend not in ("torch", "onnxruntime"):
            raise RgbdError(f"unknown backend {backend!r}; use torch or onnxruntime")
        if completion_scale not in COMPLETION_STEPS:
            raise RgbdError(f"completion_scale must be 1, 2, 4 or 8, got {completion_scale}")
        self.completion_scale, self.flip_average = completion_scale, bool(flip_average)
        self.completion_reference, self.sr_flip_average = completion_reference, bool(sr_flip_average)
        if backend == "onnxruntime" and device != "cpu":
            raise RgbdError("the onnxruntime backend runs on the CPU here; use backend='torch' for a GPU")
        self.name, self.backend, self.device = name, backend, device
        self.modules = {"completion": completion, "refiner": refiner or Refiner()}
        if error_head is not None:
            self.modules["error_head"] = error_head
        if mixer is not None:
            self.modules["mixer"] = mixer
        self.modules.update({sr_key(s): m for s, m in (sr or {}).items()})
        for s, m in (sr_corner or {}).items():
            if sr_key(s) not in self.modules:
                raise RgbdError(f"a corner-grid network for x{s} needs the x{s} network for the center grid too; pass sr={{{s}: ...}}")
            self.modules[sr_key(s, "corner")] = m
        self._runners: dict[str, object] = {}
        if getattr(completion, "step", 1) > 1 and completion_scale != 1:
            raise RgbdError(f"this completion network samples every {completion.step}th pixel itself; "
                            f"use completion_scale 1, not {completion_scale}")

    def with_max_error(self, max_error: float) -> "Repairer":
        """This Repairer (the same networks, nothing loaded again) leaving a hole where a fill's
        90 % error bound is above ``max_error`` metres."""
        _check_max_error(max_error, self.judged)
        rep = copy.copy(self)
        rep.max_error, rep.confidence = max_error, True
        return rep

    def with_completion(self, completion: nn.Module) -> "Repairer":
        """This Repairer (its refiner, settings, mixer and super-resolution) with another completion
        network, e.g. a fold network of the unseen-frame yardstick."""
        rep = copy.copy(self)
        rep.modules = {k: m for k, m in self.modules.items() if k not in ("completion", "completion_trunk", "error_head")}
        rep.modules["completion"] = completion
        rep._runners = {k: r for k, r in self._runners.items() if k in rep.modules and k != "completion"}
        if not rep.judged:
            rep.confidence, rep.max_error, rep.fallback = False, None, False
        return rep

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_pretrained(cls, name_or_path: str | Path = "default", backend: str = "torch", device: str = "cpu",
                        **kwargs) -> "Repairer":
        """Load a shipped weight set by name, a single ``.safetensors`` file, or a folder of them
        (``completion.safetensors``, ``sr_x4.safetensors``, ``error_head.safetensors`` ...; a GuidedSR
        file trained on the corner grid only, ``sr_grid`` ``corner`` in its config, serves that grid;
        a ``settings.json`` beside them holds Repairer arguments, e.g. ``{"fallback": true}``, and
        ``"refiner"``, the Refiner's, e.g. ``{"window": 9}``, as ``rgbd-repair adapt`` writes it).
        Nothing is downloaded.
        ``kwargs`` (``outliers``, ``progress``) go to the constructor."""

        p = Path(name_or_path)
        mods: dict[str, nn.Module] = {}
        if p.suffix == ".safetensors" or p.is_dir():
            roles, settings, given = folder_modules(p)
            for f, keys in roles.items():
                m = load_module(f, device=device)
                mods.update({k: m for k in keys})
            refiner = Refiner(**given) if given is not None else None
            label = str(p)
        else:
            ws = get_weight_set(str(name_or_path))
            for key, wf in ws.files.items():
                mods[key] = load_module(wf.path, wf.sha256, device=device)
            refiner, settings = Refiner(**ws.refiner), ws.settings
            label = f"{ws.name} v{ws.version}"
        keys = {k: parse_sr_key(k) for k in mods}
        sr = {p[0]: mods[k] for k, p in keys.items() if p and p[1] == "center"}
        corner = {p[0]: mods[k] for k, p in keys.items() if p and p[1] == "corner"}
        return cls(mods.get("completion"), sr, refiner, backend=backend, device=device, name=label,
                   sr_corner=corner, error_head=mods.get("error_head"), mixer=mods.get("mixer"),
                   **{**settings, **kwargs})

    @property
    def judged(self) -> bool:
        """Whether the fills get an expected error (an error head, or a fill mixer that mixes)."""
        return "error_head" in self.modules or self.mix

    @property
    def scales(self) -> list[int]:
        return sorted({p[0] for k, m in self.modules.items() if m is not None and (p := parse_sr_key(k))})

    def sr_module_key(self, scale: int, grid: str = "center") -> str:
        """The name of the module that super-resolves ``grid`` input at ``scale``: the set's
        corner-grid network (``sr_x4_corner``) where it has one, else ``sr_x4``."""
        key = sr_key(scale, grid)
        return key if key in self.modules else sr_key(scale)

    def module(self, key: str) -> nn.Module:
        """The network ``key`` (``completion``, ``refiner``, ``sr_x4``, ``sr_x4_corner`` ...), or one
        clear error naming the scales the set has."""
        module = self.modules.get(key)
        if module is None:
            what = "completion" if key == "completion" else f"super-resolution x{key[4:]}"
            have = ", ".join(f"x{s}" for s in self.scales) or "none"
            raise RgbdError(f"weights {self.name} have no {what} network (super-resolution scales: {have})")
        return module

    def _runner(self, key: str, make=None):
        """The runner of module ``key`` (built once; ``make()`` builds a module not yet held,
        such as a completion network's trunk)."""
        if key not in self._runners:
            if key not in self.modules and make is not None:
                self.modules[key] = make()
            module = self.module(key)
            if key.startswith("sr_x"):
                kind = "sr_guided" if isinstance(module, GuidedSR) else "sr"
            else:
                kind = getattr(module, "graph_kind", key)
            # The refiner has no weights and runs in PyTorch under both backends: exported, its
            # in-place accumulations into shifted slices become slice-update nodes that
            # onnxruntime ran 20 times slower (250 ms against 12 ms, 640x480, window 5).
            ort = self.backend == "onnxruntime" and key != "refiner"
            self._runners[key] = _OrtRunner(kind, module) if ort else _TorchRunner(module, self.device)
        return self._runners[key]

    def completion_grid(self, shape: tuple[int, int]) -> int:
        """The pixel step the completion network runs on for a frame of ``shape`` (h, w):
        :func:`completion_step` of ``completion_scale``, or of the network's own ``step`` where it
        has one (:class:`rgbd_repair.nn.completion.GuidedCompletion` with ``step`` > 1 takes the
        full-resolution frame and samples that grid itself; on a smaller frame, whose grid is
        finer, its trunk runs alone on that grid)."""
        return self._completion().grid(shape)

    def _completion(self) -> Completion:
        mixer = self._runner("mixer") if self.mix else None
        head = self._runner("error_head") if self.confidence and mixer is None else None
        return Completion(self.modules["completion"], self._runner, self.completion_scale,
                          self.completion_reference, self.flip_average, head, self.fallback, mixer,
                          getattr(self.modules.get("mixer"), "step", 4))

    # ------------------------------------------------------------------ stages
    def _complete(self, depth: np.ndarray, keep_measured: bool, rgb: np.ndarray, drop: bool = True):
        """Completion on the frame's grid (:func:`completion_step`); ``rgb`` at the depth's size.
        ``(depth, filled, confidence)``: ``confidence`` the expected absolute error of each fill
        and its 90 % bound (0 at measured pixels; None without ``confidence``); fills whose bound
        is above ``max_error`` are dropped
        (0, not filled) unless ``drop`` is False (super-resolution needs every pixel: it drops them
        at the output, :meth:`_drop_hr`)."""
        if self.outliers == "drop":
            depth = np.where(drop_outliers(depth), 0, depth).astype(np.float32)
        mask = depth > 0
        if mask.all():
            zero = np.zeros(depth.shape, np.float32)
            return depth.copy(), np.zeros_like(mask), (zero, zero) if self.confidence else None
        if self.modules.get("completion") is None:
            self._runner("completion")  # the clear error for weights without a completion network
        fill = self._completion()(depth, rgb)
        out = np.where(mask, depth, fill.depth) if keep_measured else fill.depth
        filled = ~mask
        bound = fill.bound if fill.bound is None else self.calibrated_bound(fill.bound)
        if self.max_error is not None and drop:  # against the 90 % error bound
            dropped = filled & (bound > self.max_error)
            out, filled = np.where(dropped, 0.0, out), filled & ~dropped
        return out.astype(np.float32, copy=False), filled, (fill.error, bound) if self.confidence else None

    def calibrated_bound(self, bound: np.ndarray) -> np.ndarray:
        """The error head's 90 % bound as calibrated for ``camera_kind`` (piecewise linear through
        the knots, proportional beyond the last; unchanged without a calibration)."""
        knots = self.bound_calibration.get(self.camera_kind or "", self.bound_calibration.get("*"))
        return bound if knots is None else apply_bound_calibration(bound, knots)

    def _drop_hr(self, depth_hr: np.ndarray, filled_hr: np.ndarray, conf_lr, scale: int, grid: str):
        """The error map at the output resolution (each output pixel that of its nearest input
        pixel) and, with ``max_error``, the output pixels of fills whose 90 % error bound is
        above it dropped (0). ``conf_lr``: ``(error, bound)`` at the input's size, or None."""
        if conf_lr is None:
            return depth_hr, filled_hr, None
        error, bound = (np.where(filled_hr, upsample(c, scale, "nearest", grid), 0.0).astype(np.float32) for c in conf_lr)
        if self.max_error is not None:
            dropped = filled_hr & (bound > self.max_error)
            depth_hr, filled_hr = np.where(dropped, 0.0, depth_hr).astype(np.float32), filled_hr & ~dropped
        return depth_hr, filled_hr, (error, bound)

    def _refine(self, rgb: np.ndarray, depth: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
        if keep is not None and keep.all():  # every pixel kept: the filter's output would be discarded
            return depth.copy()
        out = self._runner("refiner")(nchw(depth), nchw(rgb))[0, 0].astype(np.float32)
        return np.where(keep, depth, out) if keep is not None else out

    def complete(self, rgb: np.ndarray, depth: np.ndarray, keep_measured: bool = True) -> RepairResult:
        """Fill the holes (depth == 0). ``rgb`` (the same size) guides a colour-guided completion
        network (:class:`rgbd_repair.nn.completion.GuidedCompletion`) and is passed through."""
        _check_frame(rgb, depth)
        self._same_size(rgb, depth)
        t = time.perf_counter()
        out, filled, conf = self._complete(depth, keep_measured, rgb)
        return RepairResult(out, rgb.copy(), filled, 1, {"complete": 1e3 * (time.perf_counter() - t)},
                            ~filled if keep_measured else None, *(conf or (None, None)))

    def refine(self, rgb: np.ndarray, depth: np.ndarray, keep_measured: bool = True) -> RepairResult:
        """Colour-guided joint bilateral refinement; small holes with valid neighbours get filled."""
        _check_frame(rgb, depth)
        self._same_size(rgb, depth)
        t = time.perf_counter()
        mask = depth > 0
        out = self._refine(rgb, depth, mask if keep_measured else None)
        return RepairResult(out, rgb.copy(), (~mask) & (out > 0), 1, {"refine": 1e3 * (time.perf_counter() - t)},
                            mask if keep_measured else None)

    def upsample(self, rgb_hr: np.ndarray, depth_lr: np.ndarray, scale: int | None = None,
                 keep_measured: bool = True, grid: str = "center") -> RepairResult:
        """Guided super-resolution of ``depth_lr`` (h x w) to exactly ``scale*h`` x ``scale*w``,
        guided by ``rgb_hr`` at that size (up to ``scale - 1`` pixels more or less in each axis
        are accepted: :func:`fit_colour`). ``grid`` says where a low-resolution pixel sits
        (:mod:`rgbd_repair.core.sampling`): ``center`` for real low-resolution sensors and resized
        images, ``corner`` for every s-th pixel. Holes in ``depth_lr`` are completed first. With
        ``keep_measured`` on the corner grid every measured pixel ``(i, j)`` appears unchanged at
        ``(i*scale, j*scale)``; on the center grid a low-resolution pixel is the average of a
        block, not one output pixel, so nothing is put back. The holes of ``depth_lr`` are
        completed on the grid of its own size (:func:`completion_step`: every pixel of a 160x120
        input, where ``realtime``'s every 4th pixel would leave a 40x30 grid; Middlebury x4 lost
        6 % of its RMSE to that)."""
        check_grid(grid)
        _check_frame(rgb_hr, depth_lr, "depth_lr")
        h, w = depth_lr.shape
        if scale is None:
            scale = max(1, int(round(rgb_hr.shape[0] / max(h, 1))))
        _check_size(depth_lr, "depth_lr", scale)
        rgb_hr = fit_colour(rgb_hr, h, w, scale)
        t = time.perf_counter()
        rgb_lr = downsample(rgb_hr, scale, "nearest", grid=grid)
        measured = depth_lr > 0
        filled_lr = np.zeros_like(measured)
        zero = np.zeros(measured.shape, np.float32)
        conf_lr = (zero, zero) if self.confidence else None
        if not measured.all():
            depth_lr, filled_lr, conf_lr = self._complete(depth_lr, True, rgb_lr, drop=False)
        t1 = time.perf_counter()
        depth, rgb_out, kept = self._sr(rgb_lr, depth_lr, scale, rgb_hr, measured if keep_measured else None, grid)
        depth, filled_hr, conf = self._drop_hr(depth, _filled_hr(filled_lr, scale, grid), conf_lr, scale, grid)
        return RepairResult(depth, rgb_out, filled_hr, scale,
                            {"complete": 1e3 * (t1 - t), "upsample": 1e3 * (time.perf_counter() - t1)}, kept,
                            *(conf or (None, None)))

    def _sr(self, rgb_lr: np.ndarray, depth_lr: np.ndarray, scale: int, rgb_hr: np.ndarray | None,
            keep: np.ndarray | None, grid: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Super-resolve ``depth_lr`` on ``grid`` with the set's network for it (the corner-grid
        network, ``sr_x4_corner``, where the set has one: :meth:`sr_module_key`), in tiles of
        ``SR_TILE`` output pixels with ``SR_OVERLAP`` of context (:class:`rgbd_repair.pipeline.stages.SuperResolution`),
        then put the kept measured pixels back (corner grid only); returns (depth metres, uint8
        colour, mask of output pixels holding a kept measured value). The colour is ``rgb_hr``
        where given, else the network's (paper network) or the bicubic up-sampled colour (GuidedSR)."""
        key = self.sr_module_key(scale, grid)
        runner = self._runner(key)  # first: the clear error where the set has no such scale
        net = SuperResolution(self.modules[key], runner, scale, self.sr_flip_average)
        out = net(rgb_lr, depth_lr, rgb_hr, grid, SR_TILE, SR_OVERLAP, MIN_OVERLAP_LR, self.progress)
        depth, kept = out.depth, None
        if keep is not None and grid == "corner":
            depth[::scale, ::scale][keep] = depth_lr[keep]
            kept = np.zeros(depth.shape, bool)
            kept[::scale, ::scale] = keep
        return depth, out.rgb.copy(), kept

    def repair(self, rgb: np.ndarray, depth: np.ndarray, scale: int = 1, keep_measured: bool = True,
               grid: str = "center") -> RepairResult:
        """All three stages: complete, refine, and (``scale`` > 1) super-resolve on ``grid``
        (see :meth:`upsample`).

        ``rgb`` may be at the depth's size (the output colour then comes from the network) or
        already about ``scale`` times larger (:func:`fit_colour`; it is then the guide and the
        output colour)."""
        check_grid(grid)
        _check_frame(rgb, depth, "depth", scale)
        h, w = depth.shape
        rgb_hr = None
        if scale > 1 and rgb.shape[:2] != (h, w):
            rgb_hr = fit_colour(rgb, h, w, scale)
            rgb = downsample(rgb_hr, scale, "nearest", grid=grid)
        self._same_size(rgb, depth)
        times = {}
        t = time.perf_counter()
        completed, filled, conf = self._complete(depth, keep_measured, rgb, drop=scale == 1)
        times["complete"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        refined = self._refine(rgb, completed, ~filled if keep_measured else None)
        refined = np.where(refined > 0, refined, completed)
        if scale == 1 and self.max_error is not None:  # dropped fills stay missing
            refined = np.where((depth <= 0) & ~filled, 0.0, refined).astype(np.float32)
        times["refine"] = 1e3 * (time.perf_counter() - t)
        if scale == 1:
            return RepairResult(refined, rgb.copy(), filled, 1, times, ~filled if keep_measured else None,
                                *(conf or (None, None)))
        t = time.perf_counter()
        depth_hr, rgb_out, kept = self._sr(rgb, refined, scale, rgb_hr, ~filled if keep_measured else None, grid)
        times["upsample"] = 1e3 * (time.perf_counter() - t)
        depth_hr, filled_hr, conf = self._drop_hr(depth_hr, _filled_hr(filled, scale, grid), conf, scale, grid)
        return RepairResult(depth_hr, rgb_out, filled_hr, scale, times, kept, *(conf or (None, None)))

    @staticmethod
    def _same_size(rgb: np.ndarray, depth: np.ndarray) -> None:
        check_pair(rgb, depth)
