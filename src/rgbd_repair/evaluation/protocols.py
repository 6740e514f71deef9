"""``rgbd-repair evaluate``: ours and every baseline on the same frames and the same holes.

Completion protocol (SPEC "Where we aim"): a frame's own hole map is shrunk 8x (nearest),
shifted by a few cells, dilated once or twice and grown back; the measured pixels it covers are
hidden and scored. NYU-v2 frames are hole-filled, so they borrow the hole map of a sensor frame
of the test sources (TUM, SUN3D, Redwood; in turn). The seed fixes every hole.

Super-resolution protocol: the low-resolution input is ``--downsample`` (nearest: every
``scale``-th pixel; bilinear / bicubic: that kernel then the same grid) of the reference; the
colour image stays at full resolution; scores over valid reference pixels after a 6-pixel
border crop (RMSE in cm; Middlebury also on its 0..255 disparity scale).

Writes ``results.json`` (method -> source -> metric), ``results.md``, ``per_frame.csv``, an
error histogram per method and side-by-side panels for the first frames.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..classical.fills import COMPLETION_BASELINES, nearest_fill
from ..classical.upsampling import SR_BASELINES
from ..core.errors import RgbdError
from ..core.sampling import DOWNSAMPLERS, downsample
from ..data.holes import evaluation_holes
from ..io.depth import (
    MIDDLEBURY_FOCAL_BASELINE_MM,
    get_format,
    read_depth,
    read_depth_raw,
)
from ..io.images import read_rgb
from ..io.index import Frame, read_index
from ..pipeline.repairer import Repairer
from .metrics import (
    depth_errors,
    middlebury_disparity_rmse,
    normalised_mae,
    psnr,
    region_errors,
    rmse_cm_cropped,
)
from .report import PANEL_FRAMES, _aggregate, _finish, _panel

COMPLETION_SOURCES = ("nyuv2", "tum_fr1_xyz", "sun3d", "redwood")


SR_SOURCES = ("nyuv2", "middlebury")


HOLE_DONORS = ("tum_fr1_xyz", "sun3d", "redwood")


def spread_frames(data: str | Path, split: str, sources, limit: int | None) -> list[Frame]:
    """The index's frames of ``sources`` in ``split``, at most ``limit`` a source spread evenly over
    its sequence (every frame without ``limit``)."""
    frames = []
    for s in sources:
        fs = read_index(data, source=s, split=split)
        if limit:
            # spread the frames over the sequence rather than taking the first few
            fs = [fs[i] for i in np.linspace(0, len(fs) - 1, min(limit, len(fs))).round().astype(int)] if fs else []
        frames += fs
    if not frames:
        raise RgbdError(f"{data}: no frames of {', '.join(sources)} in split {split!r}")
    return frames


def _ours_completion(weights: str, backend: str):
    rep = Repairer.from_pretrained(weights, backend=backend)
    return {
        "ours_complete": lambda rgb, d: rep.complete(rgb, d).depth,
        "ours_complete_refine": lambda rgb, d: rep.repair(rgb, d).depth,
    }


def _hole_donors(data, split: str, seed: int) -> list[np.ndarray]:
    donors = []
    for s in HOLE_DONORS:
        for f in read_index(data, source=s, split=split):
            donors.append(read_depth(f.depth_path, f.depth_format, validate=False) == 0)
    return donors


def evaluate_completion(data, split: str = "test", sources=COMPLETION_SOURCES, limit: int | None = None,
                        out: str | Path = "eval_completion", weights: str | None = "default", backend: str = "torch",
                        methods: list[str] | None = None, seed: int = 0, progress: bool = True) -> dict:
    """Completion scores per method and source; writes the files in ``out`` and returns the table."""

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frames = spread_frames(data, split, sources, limit)
    fns = dict(_ours_completion(weights, backend)) if weights else {}
    fns.update(COMPLETION_BASELINES)
    if methods:
        unknown = set(methods) - set(fns)
        if unknown:
            raise RgbdError(f"unknown methods {sorted(unknown)}; known: {sorted(fns)}")
        fns = {k: v for k, v in fns.items() if k in methods}
    donors = _hole_donors(data, split, seed) if any(f.source == "nyuv2" for f in frames) else []
    per_frame, errors, times = [], {m: [] for m in fns}, {m: [] for m in fns}
    bysrc: dict[str, dict[str, list[dict]]] = {}
    for i, f in enumerate(tqdm(frames, desc="evaluate completion", unit="frame", disable=not progress)):
        rgb, gt = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
        rng = np.random.default_rng([seed, i])
        own = gt == 0
        if not own.any() or own.mean() < 0.005:
            own = donors[int(rng.integers(len(donors)))] if donors else own
            if own.shape != gt.shape:

                own = cv2.resize(own.astype(np.uint8), gt.shape[::-1], interpolation=cv2.INTER_NEAREST).astype(bool)
        hidden = evaluation_holes(own, rng) & (gt > 0)
        raw = np.where(hidden, 0, gt).astype(np.float32)
        outputs = {}
        for m, fn in fns.items():
            t = time.perf_counter()
            pred = fn(rgb, raw)
            times[m].append(1e3 * (time.perf_counter() - t))
            outputs[m] = pred
            r = region_errors(pred, gt, hidden)
            row = {"source": f.source, "frame": f.frame, "method": m, "ms": times[m][-1],
                   "norm_mae_hidden": normalised_mae(pred, gt, hidden), "psnr_hidden": psnr(pred, gt, hidden)}
            for region, e in r.items():
                for k, v in e.items():
                    row[f"{k}_{region}"] = v
            per_frame.append(row)
            bysrc.setdefault(f.source, {}).setdefault(m, []).append(row)
            errors[m].append(np.abs(pred[hidden] - gt[hidden]))
        if i < PANEL_FRAMES:
            _panel(out / f"panel_{f.source}_{f.frame}.png", rgb, raw, gt, outputs, hidden)
    table = _aggregate(bysrc)
    _finish(out, "completion", table, per_frame, errors, "absolute error on hidden pixels (m)",
            [("rmse_hidden", "RMSE hidden (m)"), ("mae_hidden", "MAE hidden (m)"), ("rel_hidden", "REL hidden"),
             ("delta1_hidden", "δ<1.25"), ("delta2_hidden", "δ<1.25²"), ("delta3_hidden", "δ<1.25³"),
             ("norm_mae_hidden", "paper norm. MAE"), ("norm_mae_hidden_max", "max"), ("norm_mae_hidden_min", "min"),
             ("rmse_observed", "RMSE observed"), ("rmse_all", "RMSE all")],
            [f"Frames: split {split}, {len(frames)} frames, seed {seed}. Hidden = measured pixels under the grown hole map; "
             "observed = the other measured pixels; all = both. 'paper norm. MAE' is the paper's metric: MAE of depth "
             "scaled to [0, 1] by each frame's min..max, averaged over frames (max/min over frames)."])
    return table


def _ours_sr(weights: str, backend: str, grid: str):
    rep = Repairer.from_pretrained(weights, backend=backend)
    return {"ours": lambda rgb, d, s: rep.upsample(rgb, d, s, grid=grid).depth}


# Published x4 / x8 results under the literature protocol (DCTNet, CVPR 2022, trained on NYU-v2,
# run by its authors' code and weights), for the table beside ours: source -> scale -> value
# (Middlebury in disparity levels, RGB-D-D in cm), and the bicubic numbers of the same runs.
PUBLISHED_DCTNET = {"middlebury": {4: 1.10, 8: 2.05}, "rgbdd": {4: 1.08, 8: 1.77}}


PUBLISHED_BICUBIC = {"middlebury": {4: 2.28, 8: 3.98}, "rgbdd": {4: 1.92, 8: 3.20}}


def _disparity(f: Frame) -> tuple[np.ndarray, int]:
    return read_depth_raw(f.depth_path).astype(np.float32), int(f.depth_format.rsplit("dmin", 1)[1])


def evaluate_sr(data, split: str = "test", sources=SR_SOURCES, scale: int = 4, downsampler: str = "nearest",
                limit: int | None = None, out: str | Path = "eval_sr", weights: str | None = "default",
                backend: str = "torch", methods: list[str] | None = None, progress: bool = True,
                protocol: str = "ours") -> dict:
    """Super-resolution scores per method and source; writes the files in ``out``.

    ``protocol="ours"``: the low resolution is ``downsampler`` on the corner grid (every
    ``scale``-th pixel for nearest); RMSE in cm over valid pixels after a 6-pixel crop
    (Middlebury also on its disparity scale). ``protocol="literature"`` (DKN, FDSR, DCTNet):
    bicubic down-sampling on the center grid (PIL's ``resize``) of the reference cropped to a
    multiple of ``scale``; RMSE per frame, then the mean; NYU-v2 and RGB-D-D in cm (6-pixel crop on
    NYU-v2 only), Middlebury on its 0..255 disparity scale: the disparity image itself is
    down-sampled, the baselines up-sample disparity, ours up-samples the depth it encodes and is
    converted back; both images clipped to 0..255."""


    if downsampler not in DOWNSAMPLERS:
        raise RgbdError(f"unknown --downsample {downsampler!r}; use one of {DOWNSAMPLERS}")
    if protocol not in ("ours", "literature"):
        raise RgbdError(f"unknown protocol {protocol!r}; use ours or literature")
    lit = protocol == "literature"
    grid, method = ("center", "bicubic") if lit else ("corner", downsampler)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frames = spread_frames(data, split, sources, limit)
    fns = dict(_ours_sr(weights, backend, grid)) if weights else {}
    fns.update(SR_BASELINES)
    if methods:
        unknown = set(methods) - set(fns)
        if unknown:
            raise RgbdError(f"unknown methods {sorted(unknown)}; known: {sorted(fns)}")
        fns = {k: v for k, v in fns.items() if k in methods}
    per_frame, errors = [], {m: [] for m in fns}
    bysrc: dict = {}
    for i, f in enumerate(tqdm(frames, desc=f"evaluate sr x{scale} ({protocol})", unit="frame", disable=not progress)):
        rgb, gt = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
        h, w = (gt.shape[0] // scale) * scale, (gt.shape[1] // scale) * scale
        rgb, gt = rgb[:h, :w], gt[:h, :w]
        midd = f.depth_format.startswith("middlebury")
        if lit and midd:  # the literature's Middlebury: disparity levels in, disparity levels out
            disp, dmin = _disparity(f)
            disp = disp[:h, :w]
            fmt = get_format(f.depth_format)
            lr_disp = downsample(disp, scale, method, depth=True, grid=grid)
            lr = np.where(lr_disp > 0, MIDDLEBURY_FOCAL_BASELINE_MM / 1000.0 / (lr_disp + dmin + 1e-9), 0).astype(np.float32)
            ref, scored = disp, disp > 0
        else:
            lr = downsample(gt, scale, method, depth=True, grid=grid)
            ref, scored = gt, gt > 0
        b = 6 if (not lit or f.source == "nyuv2") else 0
        crop = np.zeros_like(scored)
        crop[b : h - b, b : w - b] = True
        outputs = {}
        for m, fn in fns.items():
            if lit and midd and m != "ours":
                inp = nearest_fill(None, lr_disp) if (lr_disp == 0).any() else lr_disp
            else:
                inp = lr if m == "ours" else (nearest_fill(None, lr) if (lr == 0).any() else lr)
            t = time.perf_counter()
            pred = fn(rgb, inp, scale) if m == "ours" else fn(rgb, inp, scale, grid)
            ms = 1e3 * (time.perf_counter() - t)
            if lit and midd:
                if m == "ours":  # depth back to disparity levels
                    pred = np.where(pred > 0, MIDDLEBURY_FOCAL_BASELINE_MM / 1000.0 / np.maximum(pred, 1e-6) - dmin, 0)
                pred = np.clip(pred, 0, 255)
            outputs[m] = pred
            sel = crop & scored
            rmse = float(np.sqrt(np.mean((pred[sel].astype(np.float64) - ref[sel]) ** 2)))
            row = {"source": f.source, "frame": f.frame, "method": m, "ms": ms}
            if lit:
                row["rmse"] = rmse if midd else 100.0 * rmse
            else:
                e = depth_errors(pred, gt, crop)
                row.update({"rmse_cm": rmse_cm_cropped(pred, gt), "mae_cm": 100 * e["mae"], "rel": e["rel"],
                            "delta1": e["delta1"], "psnr_db": psnr(pred, gt, crop)})
                if midd:
                    row["disp_rmse"] = middlebury_disparity_rmse(pred, gt, int(f.depth_format.rsplit("dmin", 1)[1]))
            per_frame.append(row)
            bysrc.setdefault(f.source, {}).setdefault(m, []).append(row)
            scale_err = 1.0 if (lit and midd) else 100.0
            errors[m].append(scale_err * np.abs(pred[sel] - ref[sel]))
        if i < PANEL_FRAMES:
            _panel(out / f"panel_{f.source}_{f.frame}.png", rgb, lr, gt, {k: (v if not (lit and midd) else
                   np.where(v > 0, MIDDLEBURY_FOCAL_BASELINE_MM / 1000.0 / (v + dmin), 0)) for k, v in outputs.items()}, gt > 0)
    table = _aggregate(bysrc)
    if lit:
        metrics = [("rmse", "RMSE (cm; Middlebury: disparity levels)"), ("rmse_max", "worst frame")]
        notes = [f"Frames: split {split}, {len(frames)} frames. Literature protocol: bicubic down-sampling by {scale} on "
                 "the center grid (PIL) of the reference cropped to a multiple of the scale; RMSE per frame, then the mean; "
                 "6-pixel crop on NYU-v2 only; Middlebury on the 0..255 disparity scale (clipped), valid pixels only.",
                 "Published (DCTNet, CVPR 2022, the authors' code and weights, their frames): "
                 + "; ".join(f"{src} x{scale}: DCTNet {v[scale]:.2f}, bicubic {PUBLISHED_BICUBIC[src][scale]:.2f}"
                             for src, v in PUBLISHED_DCTNET.items() if scale in v)]
    else:
        metrics = [("rmse_cm", "RMSE (cm)"), ("rmse_cm_max", "worst RMSE"), ("mae_cm", "MAE (cm)"), ("rel", "REL"),
                   ("delta1", "δ<1.25"), ("psnr_db", "PSNR (dB, peak 10 m)"), ("disp_rmse", "Middlebury disp. RMSE")]
        notes = [f"Frames: split {split}, {len(frames)} frames. Low resolution: {downsampler} down-sampling by {scale} "
                 f"onto the every-{scale}th-pixel (corner) grid; 6-pixel border crop; valid reference pixels only."]
    _finish(out, f"super-resolution x{scale} ({protocol} protocol, {method} down-sampling)", table, per_frame, errors,
            "absolute error (cm; Middlebury literature: levels)", metrics, notes)
    return table


def task_sources(data, split: str, task: str) -> tuple[str, ...]:
    """Every source of ``split`` in the index that fits ``task``: completion takes all (frames
    without holes borrow a sensor's hole map); super-resolution the dense ones (index
    ``holes = no``) and Middlebury (missing only at occlusions)."""
    frames = read_index(data, split=split)
    if task == "completion":
        keep = [f.source for f in frames]
    else:
        keep = [f.source for f in frames if not f.holes or f.depth_format.startswith("middlebury")]
    return tuple(dict.fromkeys(keep))
