"""The networks as the Repairer calls them: one interface per task, the grid logic beside it.

:class:`Completion` takes the full-resolution frame and returns the fill (:class:`Fill`), whatever
the network: which pixel grid it runs on (:func:`completion_step`), whether a
:class:`rgbd_repair.nn.completion.GuidedCompletion` with ``step`` > 1 samples that grid itself or its
trunk runs alone on a finer one, which initial fill it reads and on which grid, the
mirrored-input average and the near-depth floor. :class:`SuperResolution` takes the
low-resolution depth on its pixel grid and the colour and returns the up-sampled depth
(:class:`Upsampled`), whatever the network: GuidedSR's inputs and its mirrored-input average on
the center grid, the paper network's RGB-D in and out and its corner-grid resampling, and the
tiles (aligned to the phase of GuidedSR's strided layers) that bound its memory.

Both run a network through a *runner*: a callable on NumPy arrays (PyTorch or onnxruntime, see
:class:`rgbd_repair.Repairer`), so the same code serves both backends. What is left to the
Repairer is the cascade: complete -> keep measured -> refine -> super-resolve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from ..classical.candidates import classical_candidates, grid_distance
from ..classical.fills import initial_fill, nearest_fill_distance
from ..classical.upsampling import sr_base
from ..core.sampling import regrid, upsample
from ..nn.common import from_rgbd, to_rgbd
from ..nn.super_resolution import GuidedSR, guided_inputs

COMPLETION_REFERENCE = (480, 640)


COMPLETION_STEPS = (1, 2, 4, 8)  # the grids a completion network can run on (``completion_scale``)


Runner = Callable[..., np.ndarray]


def nchw(a: np.ndarray) -> np.ndarray:
    """(1, C, H, W) float32, one copy at most (the runners only read their inputs)."""
    if a.ndim == 2:
        return np.ascontiguousarray(a, dtype=np.float32)[None, None]
    return np.ascontiguousarray(a.transpose(2, 0, 1), dtype=np.float32)[None]


def completion_step(shape: tuple[int, int], completion_scale: int,
                    reference: tuple[int, int] | None = COMPLETION_REFERENCE) -> int:
    """The pixel step a frame of ``shape`` (h, w) is completed on: ``completion_scale`` for a
    frame of ``reference``'s size or larger; for a smaller one, half the step for each halving
    of its side (the geometric mean of both sides, the halvings rounded), at least 1, so that a
    320x240 frame keeps the grid density of a 640x480 one (``realtime``: every 2nd pixel, not
    an 80x60 grid of every 4th) and never costs more than it. ``reference`` None:
    ``completion_scale`` whatever the size."""
    if reference is None:
        return completion_scale
    ratio = (shape[0] * shape[1]) / float(reference[0] * reference[1])
    if ratio >= 1.0:
        return completion_scale
    halvings = int(round(-0.5 * np.log2(max(ratio, 1e-12))))
    return max(1, completion_scale >> halvings)


@dataclass
class Fill:
    """A completion network's estimate of a full-resolution frame: ``depth`` (H, W) float32
    metres everywhere, measured pixels included as the network returns them (the Repairer puts
    the measured values back); ``grid`` the pixel step the network ran on (1: every pixel, or a
    network that samples its grid itself). ``error`` (H, W) float32 metres: the expected
    absolute error of each pixel's estimate where an :class:`rgbd_repair.nn.error_head.ErrorHead`
    ran (None otherwise); ``fallback`` (H, W) bool, where the nearest-valid-pixel fill replaced
    the network's because its expected error was lower (None: no fallback); ``bound`` (H, W)
    float32 metres, the 90th percentile of that error (9 fills in 10 are within it). Where a
    :class:`rgbd_repair.nn.mixer.FillMixer` ran, ``depth`` is the mix of the network's and the
    classical fills, ``error`` and ``bound`` those of the mix."""

    depth: np.ndarray
    grid: int = 1
    error: np.ndarray | None = None
    fallback: np.ndarray | None = None
    bound: np.ndarray | None = None


class Completion:
    """A completion network (:class:`rgbd_repair.nn.completion.CompletionNet` or
    :class:`rgbd_repair.nn.completion.GuidedCompletion`) behind one call: ``Completion(...)(depth,
    rgb) -> Fill`` on the full-resolution frame (``depth`` metres with 0 in the holes, ``rgb``
    uint8 HxWx3 at its size, read only by networks that take colour).

    ``runner_for(key, make)`` returns the runner of module ``key``: ``"completion"`` (``net``),
    or ``"completion_trunk"`` (``make()``, the trunk of a network with ``step`` > 1, built once
    by the caller's cache). The grid (:meth:`grid`): ``completion_scale`` s > 1 runs a step-1
    network on every s-th pixel (:mod:`rgbd_repair.core.sampling`'s corner grid) with its initial fill
    computed there, and interpolates the estimate (measured grid pixels put back) bilinearly to
    full size. A network with ``step`` k > 1 takes the full-resolution frame and samples every
    k-th pixel itself, reading its initial fill on that grid; on a frame smaller than
    ``reference``, whose grid is finer (:func:`completion_step`), its trunk runs alone on that
    grid. A coarse grid without a measured pixel falls back to every pixel. ``flip_average``
    also runs the network on the left-right mirrored inputs and averages the two estimates. A
    filled pixel is never closer than 0.9 x the 1st percentile of the measured depth of the grid
    the network saw (a percentile, not the minimum, so that a few spurious near readings do not
    pull it down). ``mixer_runner`` (a :class:`rgbd_repair.nn.mixer.FillMixer`'s, of grid
    ``mixer_step``) then mixes that fill with the classical ones (:func:`mixer_inputs`) and gives
    the mix's expected error and bound; else ``error_runner`` (an
    :class:`rgbd_repair.nn.error_head.ErrorHead`'s) gives the network fill's."""

    def __init__(self, net: nn.Module, runner_for: Callable[[str, Callable[[], nn.Module]], Runner],
                 completion_scale: int = 1, reference: tuple[int, int] | None = COMPLETION_REFERENCE,
                 flip_average: bool = False, error_runner: Runner | None = None, fallback: bool = False,
                 mixer_runner: Runner | None = None, mixer_step: int = 4) -> None:
        self.net, self.runner_for = net, runner_for
        self.completion_scale, self.reference, self.flip_average = completion_scale, reference, flip_average
        self.error_runner, self.fallback = error_runner, fallback
        self.mixer_runner, self.mixer_step = mixer_runner, mixer_step

    @property
    def step(self) -> int:
        """The network's own grid step (> 1: it samples that grid from the full-resolution frame)."""
        return getattr(self.net, "step", 1)

    def grid(self, shape: tuple[int, int]) -> int:
        """The pixel step the network runs on for a frame of ``shape`` (h, w): :func:`completion_step`
        of ``completion_scale``, or of the network's own ``step`` where it has one."""
        return completion_step(shape, self.step if self.step > 1 else self.completion_scale, self.reference)

    def __call__(self, depth: np.ndarray, rgb: np.ndarray) -> Fill:
        s, step, key, net = self.grid(depth.shape), self.step, "completion", self.net  # the trunk reads as net
        if step > 1 and s == step:
            s = 1  # it takes the full-resolution frame
        elif step > 1:  # a smaller frame: its trunk alone on the finer grid (docs/METHOD.md, departure 21)
            key, step = "completion_trunk", 1
        runner = self.runner_for(key, net.trunk if key == "completion_trunk" else None)
        if s > 1 and not (depth[::s, ::s] > 0).any():
            s = 1  # the coarse grid holds no measured pixel: complete at full resolution
        grid = depth[::s, ::s]
        gm = grid > 0
        seen = depth[::step, ::step] if step > 1 else grid  # the grid the network reads its fill on
        colour = (nchw(rgb[::s, ::s]),) if net.takes_rgb else ()
        seen_rgb = rgb[::step, ::step] if step > 1 else rgb[::s, ::s]
        inputs = (nchw(grid * gm), nchw(gm), *colour, nchw(initial_fill(seen, net.fill, seen_rgb)))
        pred = runner(*inputs)[0, 0]
        if self.flip_average:  # the mirrored frame's estimate, mirrored back, averaged in
            mirrored = runner(*(np.ascontiguousarray(a[..., ::-1]) for a in inputs))[0, 0]
            pred = 0.5 * (pred + mirrored[:, ::-1])
        if s > 1:
            pred = upsample(np.where(gm, grid, pred), s, "bilinear")[: depth.shape[0], : depth.shape[1]]
        # the floor is read on the grid the network saw (2 ms less at 640x480 on every 4th pixel)
        pts = seen[seen > 0]
        floor = 0.9 * float(np.percentile(pts if pts.size else depth[depth > 0], 1))
        pred = np.maximum(pred, np.float32(floor)).astype(np.float32, copy=False)
        if self.mixer_runner is not None:
            mixed, error, bound = self.mixer_runner(*mixer_inputs(depth, rgb, pred, self.mixer_step))[0]
            zero = np.float32(0.0)
            mask = depth > 0
            return Fill(mixed.astype(np.float32), s, np.where(mask, zero, error), None, np.where(mask, zero, bound))
        if self.error_runner is None:
            return Fill(pred, s)
        return self._with_error(depth, rgb, pred, s)

    def _with_error(self, depth: np.ndarray, rgb: np.ndarray, pred: np.ndarray, s: int) -> Fill:
        """The error head on the fill (measured pixels put back, as it was trained): the expected
        absolute error of the network's estimate and of the nearest fill; with ``fallback``, each
        pixel takes the fill of the lower expected error, and its error."""
        mask = depth > 0
        fill = np.where(mask, depth, pred)
        near, dist = nearest_fill_distance(depth)
        err = self.error_runner(nchw(rgb), nchw(mask), nchw(fill), nchw(near), nchw(dist))[0]
        use = (err[1] < err[0]) & ~mask if self.fallback else np.zeros_like(mask)
        at = lambda i: np.where(mask, 0.0, np.where(use, err[i + 1], err[i])).astype(np.float32)  # noqa: E731
        return Fill(np.where(use, near, pred).astype(np.float32), s, at(0), use if self.fallback else None, at(2))


def mixer_inputs(depth: np.ndarray, rgb: np.ndarray, fill: np.ndarray, step: int) -> tuple[np.ndarray, ...]:
    """A :class:`rgbd_repair.nn.mixer.FillMixer`'s inputs for a frame (``depth`` metres with 0 in
    the holes, ``rgb`` uint8 HxWx3, ``fill`` the network's estimate, H x W metres) and the mixer's
    grid ``step``: ``(rgb, mask, fill, classical, dist)`` as (1,C,.,.) float32, ``fill`` at full
    resolution with the measured pixels put back, the rest on every ``step``-th pixel: the colour,
    the validity, the classical fills (:func:`classical_candidates`) and :func:`grid_distance`.
    Training (:class:`rgbd_repair.training.mixing.MixPairs`) and the Repairer both call it."""
    grid = depth[::step, ::step]
    return (nchw(rgb[::step, ::step]), nchw(grid > 0), nchw(np.where(depth > 0, depth, fill)),
            np.ascontiguousarray(classical_candidates(depth, rgb, step))[None], nchw(grid_distance(depth, step)))


@dataclass
class Upsampled:
    """A super-resolution network's output: ``depth`` (s*h, s*w) float32 metres, at least 0;
    ``rgb`` uint8 at that size: the guide colour, or the paper network's own colour where no
    guide was given."""

    depth: np.ndarray
    rgb: np.ndarray


class SuperResolution:
    """The super-resolution network of one scale behind one call: ``SuperResolution(net,
    runner, scale)(rgb_lr, depth_lr, rgb_hr, grid, ...) -> Upsampled``, with ``depth_lr`` (h x
    w, metres, no holes) on pixel grid ``grid`` and ``rgb_hr`` the guide colour at ``scale``
    times that size (None: GuidedSR is guided by the bicubic up-sampled ``rgb_lr``, the paper
    network returns its own colour).

    A :class:`rgbd_repair.nn.super_resolution.GuidedSR` reads either grid (``guided_inputs``); with
    ``flip_average`` its run on the mirrored center-grid input is averaged in (the corner grid is
    not symmetric under a mirror). A network trained on the corner grid only (``sr``,
    ``sr_fast``) gets center-grid input resampled onto the corner grid first (:func:`regrid`).
    The output is computed in tiles of about ``tile`` output pixels a side with ``overlap``
    output pixels (at least ``min_overlap_lr`` low-resolution pixels) of context each side,
    discarded, so that memory stays bounded whatever the output size; tile origins sit on a
    multiple of 4 output pixels, so that GuidedSR's strided layers see every tile on the phase
    of the whole frame (the outputs are then identical)."""

    def __init__(self, net: nn.Module, runner: Runner, scale: int, flip_average: bool = False) -> None:
        self.net, self.runner, self.scale, self.flip_average = net, runner, scale, flip_average
        self.guided = isinstance(net, GuidedSR)

    def __call__(self, rgb_lr: np.ndarray, depth_lr: np.ndarray, rgb_hr: np.ndarray | None, grid: str,
                 tile: int, overlap: int, min_overlap_lr: int, progress: bool = False) -> Upsampled:
        s, guided = self.scale, self.guided
        h, w = depth_lr.shape
        net_grid = grid if guided else "corner"
        d_in = depth_lr if grid == net_grid else regrid(depth_lr, s, grid, net_grid)
        colour_from_net = rgb_hr is None and not guided
        if rgb_hr is None and guided:
            rgb_hr = np.clip(np.rint(upsample(rgb_lr.astype(np.float32), s, "bicubic", grid)), 0, 255).astype(np.uint8)
        mu = np.full((1, 1, 1, 1), max(float(d_in.mean()), 1e-3), np.float32)
        depth = np.zeros((h * s, w * s), np.float32)
        colour = np.zeros((h * s, w * s, 3), np.float32) if colour_from_net else None
        align = max(1, 4 // s)  # low-resolution pixels per 4 output pixels
        t_lr = -(-max(tile // s, 2) // align) * align
        o_lr = -(-max(min_overlap_lr, -(-overlap // s) + 2) // align) * align
        tiles = [(y, min(y + t_lr, h), x, min(x + t_lr, w)) for y in range(0, h, t_lr) for x in range(0, w, t_lr)]
        if progress and len(tiles) > 4:  # a long frame: say how far it is

            tiles = tqdm(tiles, desc=f"upsample x{s}", unit="tile", leave=False)

        def run_guided(hr_part: np.ndarray, d_part: np.ndarray) -> np.ndarray:
            x, _ = guided_inputs(torch.from_numpy(nchw(hr_part)), torch.from_numpy(nchw(d_part)), s, grid,
                                 torch.from_numpy(mu), base=self.net.base)
            return self.runner(x.numpy(), mu)[0, 0]

        for y0, y1, x0, x1 in tiles:
            ya, yb, xa, xb = max(y0 - o_lr, 0), min(y1 + o_lr, h), max(x0 - o_lr, 0), min(x1 + o_lr, w)
            d_t = d_in[ya:yb, xa:xb]
            hr_t = None if rgb_hr is None else rgb_hr[s * ya : s * yb, s * xa : s * xb]
            if guided:
                pred = run_guided(hr_t, d_t)
                if self.flip_average and grid == "center":
                    # the mirrored tile, padded by q columns so that it starts on a multiple of 4
                    # of the mirrored frame (the phase of the strided layers, as above)
                    q = (w - xb) * s % 4 // s
                    d_m = np.pad(d_t[:, ::-1], ((0, 0), (q, 0)), mode="edge")
                    hr_m = np.pad(hr_t[:, ::-1], ((0, 0), (q * s, 0), (0, 0)), mode="edge")
                    pred = 0.5 * (pred + run_guided(hr_m, d_m)[:, q * s :][:, ::-1])
            else:
                lr_t = rgb_lr[ya:yb, xa:xb]
                x = to_rgbd(torch.from_numpy(nchw(lr_t)), torch.from_numpy(nchw(d_t))).numpy()
                b = torch.from_numpy(nchw(sr_base(lr_t, d_t, s, hr_t)))
                rgb_t, d_out = from_rgbd(torch.from_numpy(self.runner(x, to_rgbd(b[:, :3], b[:, 3:]).numpy())))
                pred = d_out[0, 0].numpy()
                if colour is not None:
                    colour[s * y0 : s * y1, s * x0 : s * x1] = rgb_t[0].permute(1, 2, 0).numpy()[
                        s * (y0 - ya) : s * (y1 - ya), s * (x0 - xa) : s * (x1 - xa)]
            depth[s * y0 : s * y1, s * x0 : s * x1] = pred[s * (y0 - ya) : s * (y1 - ya), s * (x0 - xa) : s * (x1 - xa)]
        if colour is not None:
            rgb_hr = np.clip(np.rint(colour), 0, 255).astype(np.uint8)
        return Upsampled(np.maximum(depth, 0.0), rgb_hr)
