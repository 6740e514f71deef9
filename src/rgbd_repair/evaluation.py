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

import csv
import json
import time
from pathlib import Path

import numpy as np

from .baselines import COMPLETION_BASELINES, SR_BASELINES, nearest_fill
from .errors import RgbdError
from .holes import evaluation_holes
from .io import MIDDLEBURY_FOCAL_BASELINE_MM, Frame, read_depth, read_index, read_rgb, write_bytes_atomic, write_rgb
from .metrics import (depth_errors, middlebury_disparity_rmse, normalised_mae, psnr, region_errors,
                      rmse_cm_cropped, summarise)
from .sampling import DOWNSAMPLERS, downsample

__all__ = ["evaluate_completion", "evaluate_sr", "evaluate_unseen", "spread_frames", "task_sources", "unseen_cases",
           "run_evaluate", "COMPLETION_SOURCES", "SR_SOURCES"]

COMPLETION_SOURCES = ("nyuv2", "tum_fr1_xyz", "sun3d", "redwood")
SR_SOURCES = ("nyuv2", "middlebury")
HOLE_DONORS = ("tum_fr1_xyz", "sun3d", "redwood")
PANEL_FRAMES = 3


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
    from .repairer import Repairer

    rep = Repairer.from_pretrained(weights, backend=backend)
    return {
        "ours_complete": lambda rgb, d: rep.complete(rgb, d).depth,
        "ours_complete_refine": lambda rgb, d: rep.repair(rgb, d).depth,
    }


def _write_md(path: Path, title: str, table: dict, metrics: list[tuple[str, str]], notes: list[str]) -> str:
    lines = [f"## {title}", ""]
    for source, by_method in table.items():
        lines += [f"### {source}", "", "| method | " + " | ".join(h for _, h in metrics) + " | ms/frame |",
                  "|---|" + "---|" * (len(metrics) + 1)]
        best = {}
        for key, _ in metrics:
            vals = [m[key] for m in by_method.values() if key in m and np.isfinite(m[key])]
            if vals:
                best[key] = max(vals) if key.startswith("delta") or key.startswith("psnr") else min(vals)
        for name, m in by_method.items():
            cells = []
            for key, _ in metrics:
                v = m.get(key, float("nan"))
                s = "-" if not np.isfinite(v) else (f"{v:.4f}" if abs(v) < 10 else f"{v:.2f}")
                cells.append(f"**{s}**" if key in best and v == best[key] else s)
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {m.get('ms_per_frame', float('nan')):.0f} |")
        lines.append("")
    lines += notes
    text = "\n".join(lines) + "\n"
    write_bytes_atomic(path, text.encode())
    return text


def _histogram(path: Path, errors: dict[str, np.ndarray], xlabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    allv = np.concatenate([e for e in errors.values() if e.size] or [np.zeros(1)])
    top = float(np.percentile(allv, 99)) if allv.size else 1.0
    bins = np.linspace(0, max(top, 1e-6), 60)
    for name, e in errors.items():
        if e.size:
            ax.hist(np.clip(e, 0, top), bins=bins, histtype="step", density=True, label=name, linewidth=1.3)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("density")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.set_title("distribution of absolute errors")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def _panel(path: Path, rgb, raw, gt, outputs: dict[str, np.ndarray], scored: np.ndarray) -> None:
    from .preview import colorbar, colorize, depth_range, error_panel, _fit_height, _titled

    h = gt.shape[0]
    vmin, vmax = depth_range(gt)
    top = [_titled(_fit_height(rgb, h), "colour"), _titled(_fit_height(colorize(raw, vmin, vmax), h), "input")]
    top += [_titled(colorize(o, vmin, vmax), n) for n, o in outputs.items()]
    top.append(_titled(colorbar(h, vmin, vmax), ""))
    errs = [(n, np.where(scored, np.abs(o - gt), 0)) for n, o in outputs.items()]
    emax = float(np.percentile(np.concatenate([e[scored] for _, e in errs]), 99)) if scored.any() else 1.0
    rows = [np.concatenate(top, 1), error_panel(errs, max(emax, 1e-3))]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    write_rgb(path, np.concatenate(rows, 0))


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
    from tqdm import tqdm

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
                import cv2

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


def _aggregate(bysrc: dict) -> dict:
    table: dict[str, dict[str, dict[str, float]]] = {}
    for src, by_m in list(bysrc.items()) + [("all sources", _merge(bysrc))]:
        table[src] = {}
        for m, rows in by_m.items():
            agg = {}
            keys = [k for k in rows[0] if k not in ("source", "frame", "method", "ms") and not k.startswith("count")]
            for k in keys:
                s = summarise([r[k] for r in rows])
                agg[k] = s["mean"]
                agg[f"{k}_max"], agg[f"{k}_min"] = s["max"], s["min"]
            agg["ms_per_frame"] = float(np.median([r["ms"] for r in rows]))
            agg["frames"] = len(rows)
            table[src][m] = agg
    return table


def _merge(bysrc: dict) -> dict:
    merged: dict[str, list] = {}
    for by_m in bysrc.values():
        for m, rows in by_m.items():
            merged.setdefault(m, []).extend(rows)
    return merged


def _finish(out: Path, task: str, table: dict, per_frame: list[dict], errors: dict, xlabel: str, md_metrics, notes) -> None:
    write_bytes_atomic(out / "results.json", json.dumps({"task": task, "results": table}, indent=1, default=float).encode())
    keys = sorted({k for r in per_frame for k in r}, key=lambda k: (k not in ("source", "frame", "method", "ms"), k))
    import io as _io

    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(per_frame)
    write_bytes_atomic(out / "per_frame.csv", buf.getvalue().encode())
    _write_md(out / "results.md", f"{task} results", table, md_metrics, notes)
    _histogram(out / "error_histogram.png", {m: np.concatenate(v) if v else np.zeros(0) for m, v in errors.items()}, xlabel)


def _ours_sr(weights: str, backend: str, grid: str):
    from .repairer import Repairer

    rep = Repairer.from_pretrained(weights, backend=backend)
    return {"ours": lambda rgb, d, s: rep.upsample(rgb, d, s, grid=grid).depth}


# Published x4 / x8 results under the literature protocol (DCTNet, CVPR 2022, trained on NYU-v2,
# run by its authors' code and weights), for the table beside ours: source -> scale -> value
# (Middlebury in disparity levels, RGB-D-D in cm), and the bicubic numbers of the same runs.
PUBLISHED_DCTNET = {"middlebury": {4: 1.10, 8: 2.05}, "rgbdd": {4: 1.08, 8: 1.77}}
PUBLISHED_BICUBIC = {"middlebury": {4: 2.28, 8: 3.98}, "rgbdd": {4: 1.92, 8: 3.20}}


def _disparity(f: Frame) -> tuple[np.ndarray, int]:
    from .io import read_depth_raw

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
    from tqdm import tqdm

    from .io import get_format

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


def run_evaluate(args) -> int:
    """``rgbd-repair evaluate``."""
    weights = None if args.weights == "none" else args.weights
    methods = args.methods.split(",") if args.methods else None
    sources = tuple(args.source) if args.source else task_sources(args.data, args.split, args.task)
    if not sources:
        raise RgbdError(f"{args.data}: no source of split {args.split!r} fits task {args.task}")
    known = {f.source for f in read_index(args.data, split=args.split)}
    unknown = [s for s in sources if s not in known]
    if unknown:
        raise RgbdError(f"unknown source {unknown[0]!r} in split {args.split!r}; known: {', '.join(sorted(known))}")
    if args.task == "completion" and args.protocol == "unseen":
        folds = dict(kv.split("=", 1) for kv in (args.fold_weights or []))
        evaluate_unseen(args.data, args.out, [w for w in (weights or "").split(",") if w], folds or None,
                        tuple(args.source) if args.source else None, args.variants, args.limit, methods,
                        args.backend, args.seed, not args.quiet)
    elif args.protocol == "unseen":
        raise RgbdError("--protocol unseen is for --task completion")
    elif args.task == "completion":
        evaluate_completion(args.data, args.split, sources, args.limit, args.out,
                            weights, args.backend, methods, args.seed, not args.quiet)
    else:
        evaluate_sr(args.data, args.split, sources, args.scale, args.downsample, args.limit,
                    args.out, weights, args.backend, methods, not args.quiet, args.protocol)
    print((Path(args.out) / "results.md").read_text())
    extra = "" if args.protocol == "unseen" else ", error_histogram.png and panels"
    print(f"wrote {args.out}/results.json, results.md, per_frame.csv{extra}")
    return 0


# ----------------------------------------------------------------------------- the unseen-frame yardstick

UNSEEN_REGIONS = ("hidden", "border", "interior", "depth_edge")
UNSEEN_MIN_PIXELS = 50  # a frame enters a region's mean only with at least this many hidden pixels there


def _unseen_methods(weights: list[str], fold_weights: dict[str, str] | None, backend: str, sources) -> tuple[dict, dict]:
    """``(methods, seen)``: each shipped set as ``repair`` runs it (complete + refine), and with
    ``fold_weights`` (fold -> completion file that never trained on that fold) ``<set>_folds``:
    each source repaired by the network of its fold, with the set's refiner and settings.
    ``seen[method]`` lists the sources whose train split the method's network trained on."""
    from .data import COMPLETION_FOLDS, COMPLETION_TRAIN, fold_of
    from .models import Refiner
    from .repairer import Repairer
    from .weights import get_weight_set, load_module

    from .data import SOURCE_KINDS

    fns, seen = {}, {}
    for w in weights:
        rep = Repairer.from_pretrained(w, backend=backend)
        if "error_head" in rep.modules and not rep.confidence:  # its confidence, to read its calibration
            rep = Repairer.from_pretrained(w, backend=backend, confidence=True)

        def run(rgb, d, source, rep=rep):
            rep.camera_kind = SOURCE_KINDS.get(source)  # the error bound as `--camera` calibrates it for that sensor
            return _with_error(rep.repair(rgb, d))
        fns[w] = run
        seen[w] = sorted(COMPLETION_TRAIN) if w in ("default", "realtime") else []
    if fold_weights:
        unknown = set(fold_weights) - set(COMPLETION_FOLDS)
        if unknown:
            raise RgbdError(f"unknown fold {sorted(unknown)[0]!r}; folds: {', '.join(COMPLETION_FOLDS)}")
        missing = {fold_of(s) for s in sources} - set(fold_weights)
        if missing:
            raise RgbdError(f"no network for fold {sorted(missing)[0]!r}: give --fold-weights {sorted(missing)[0]}=FILE "
                            "(a completion network trained with that fold held out) or leave its sources out")
        recipe = weights[0] if weights and weights[0] in ("default", "realtime", "paper") else "default"
        ws = get_weight_set(recipe)
        reps = {fold: Repairer(load_module(path), refiner=Refiner(**ws.refiner), backend=backend, **ws.settings)
                for fold, path in fold_weights.items()}
        fns[f"{recipe}_folds"] = lambda rgb, d, source: _with_error(reps[fold_of(source)].repair(rgb, d))
        seen[f"{recipe}_folds"] = []
    return fns, seen


def _with_error(res) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """A repair's depth, and the 90 % error bound of each fill where the weights give one (the
    bound ``max_error`` is read against)."""
    return res.depth if res.error_bound is None else (res.depth, res.error_bound)


def unseen_cases(data, frames, variants, seed: int = 0):
    """The unseen-frame yardstick's cases, frame by frame: for each of ``frames`` (the index
    order, as :func:`evaluate_unseen` reads them), ``(frame, rgb, gt, [(variant, hidden), ...])``,
    the colour and reference depth cut to their common size and the hidden pixels of each hole
    geometry of ``variants`` (skipped where it hides nothing or every measured pixel). A frame
    without holes of its own borrows a test sensor frame's hole map (seeded by ``seed`` and its
    position)."""
    from .holes import fit_mask, variant_holes

    donors = _hole_donors(data, "test", seed)
    for i, f in enumerate(frames):
        rgb, gt = f.load()
        h, w = min(rgb.shape[0], gt.shape[0]), min(rgb.shape[1], gt.shape[1])
        rgb, gt = np.ascontiguousarray(rgb[:h, :w]), np.ascontiguousarray(gt[:h, :w])
        own = gt <= 0
        if own.mean() < 0.005 and donors:
            own = fit_mask(donors[int(np.random.default_rng([seed, i]).integers(len(donors)))], gt.shape)
        hiddens = []
        for v, variant in enumerate(variants):
            hidden = variant_holes(variant, own, np.random.default_rng([seed, i, v])) & (gt > 0)
            if hidden.any() and hidden.sum() != (gt > 0).sum():
                hiddens.append((variant, hidden))
        yield f, rgb, gt, hiddens


def evaluate_unseen(data, out: str | Path = "eval_unseen", weights: list[str] | tuple[str, ...] = ("default",),
                    fold_weights: dict[str, str] | None = None, sources=None, variants=None, limit: int | None = None,
                    methods: list[str] | None = None, backend: str = "torch", seed: int = 0,
                    progress: bool = True) -> dict:
    """The completion yardstick outside the training distribution (SPEC "Generalisation"):
    every test-split frame of ``sources`` (default: every test source) under each hole geometry
    of ``variants`` (:data:`rgbd_repair.holes.HOLE_VARIANTS`: the SPEC's protocol, shifts up to 8
    cells, holes against every edge, the frame's own border bands widened, 30-70 % holes), scored
    on the hidden pixels, on those within :data:`BORDER_BAND_PX` of an edge (``border``) and
    the rest (``interior``), and on those within :data:`DEPTH_EDGE_PX` of a depth discontinuity
    of the reference (``depth_edge``). Methods: the classical fills (``methods``; default nearest
    and OpenCV Telea), each weight set of ``weights`` and, with ``fold_weights``, the fold
    networks (each source scored by the network that never trained on its fold). A frame
    without holes of its own (NYU-v2) borrows a test sensor frame's hole map. Per source,
    variant, method and region: the mean over frames of the per-frame RMSE (m), over the frames
    with at least ``UNSEEN_MIN_PIXELS`` hidden pixels in the region, and its ratio to Telea's on
    the same frames. Writes ``results.json``, ``results.md`` and ``per_frame.csv`` in ``out``."""
    from tqdm import tqdm

    from .holes import HOLE_VARIANTS
    from .metrics import DEPTH_EDGE_PX, border_band, depth_edges, near

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    variants = list(variants or HOLE_VARIANTS)
    sources = tuple(sources or task_sources(data, "test", "completion"))
    frames = spread_frames(data, "test", sources, limit)
    base = methods or ["nearest", "opencv_telea"]
    unknown = set(base) - set(COMPLETION_BASELINES)
    if unknown:
        raise RgbdError(f"unknown classical methods {sorted(unknown)}; known: {sorted(COMPLETION_BASELINES)}")
    if "opencv_telea" not in base:
        base = [*base, "opencv_telea"]  # every ratio is to Telea
    fns = {m: (lambda rgb, d, source, f=COMPLETION_BASELINES[m]: f(rgb, d)) for m in base}
    ours, seen = _unseen_methods(list(weights), fold_weights, backend, sources)
    fns.update(ours)
    rows: list[dict] = []
    predicted: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}  # (method, source) -> (error, |err|)
    cases = unseen_cases(data, tqdm(frames, desc="unseen yardstick", unit="frame", disable=not progress), variants, seed)
    for f, rgb, gt, hiddens in cases:
        band = border_band(gt.shape)
        edge = near(depth_edges(gt), DEPTH_EDGE_PX)
        for variant, hidden in hiddens:
            regions = {"hidden": hidden, "border": hidden & band, "interior": hidden & ~band, "depth_edge": hidden & edge}
            raw = np.where(hidden, 0, gt).astype(np.float32)
            for m, fn in fns.items():
                pred = fn(rgb, raw, f.source)
                if isinstance(pred, tuple):  # a confidence: its calibration on the hidden pixels
                    pred, err = pred
                    predicted.setdefault((m, f.source), []).append((err[hidden], np.abs(pred[hidden] - gt[hidden])))
                row = {"source": f.source, "frame": f.frame, "variant": variant, "method": m,
                       "hidden_fraction": float(hidden.mean())}
                for r, mask in regions.items():
                    n = int(mask.sum())
                    row[f"{r}_count"] = n
                    row[f"{r}_rmse"] = float(np.sqrt(np.mean((pred[mask] - gt[mask]) ** 2))) if n else float("nan")
                rows.append(row)
    table = _unseen_table(rows, list(fns))
    calibration = _calibration_table(predicted)
    _unseen_write(out, table, rows, list(fns), seen, variants, len(frames), seed, calibration)
    return table


def _calibration_table(predicted: dict) -> dict:
    """method -> source (and "all sources") -> :func:`rgbd_repair.training.error_calibration`
    of the predicted against the true absolute error of every hidden pixel."""
    from .training import error_calibration

    cal: dict = {}
    for (m, src), pairs in predicted.items():
        p, e = np.concatenate([a for a, _ in pairs]), np.concatenate([b for _, b in pairs])
        cal.setdefault(m, {})[src] = error_calibration(p, e)
        allp = cal.setdefault("_pool", {}).setdefault(m, [[], []])
        allp[0].append(p)
        allp[1].append(e)
    for m, (ps, es) in cal.pop("_pool", {}).items():
        cal[m]["all sources"] = error_calibration(np.concatenate(ps), np.concatenate(es))
    return cal


def _unseen_table(rows: list[dict], methods: list[str]) -> dict:
    """source (and "all sources") -> variant (and "all") -> method -> region -> {rmse, ratio, frames}."""
    groups: dict[tuple[str, str], dict[str, list[dict]]] = {}
    for r in rows:
        for src in (r["source"], "all sources"):
            for var in (r["variant"], "all"):
                groups.setdefault((src, var), {}).setdefault(r["method"], []).append(r)
    table: dict = {}
    for (src, var), by_m in groups.items():
        telea = by_m.get("opencv_telea", [])
        for m in methods:
            rs = by_m.get(m, [])
            for region in UNSEEN_REGIONS:
                keep = [(a, t) for a, t in zip(rs, telea) if a[f"{region}_count"] >= UNSEEN_MIN_PIXELS]
                if not keep:
                    continue
                ours = float(np.mean([a[f"{region}_rmse"] for a, _ in keep]))
                ref = float(np.mean([t[f"{region}_rmse"] for _, t in keep]))
                table.setdefault(src, {}).setdefault(var, {}).setdefault(m, {})[region] = {
                    "rmse": ours, "ratio_to_telea": ours / ref if ref > 0 else float("nan"), "frames": len(keep)}
    return table


def _unseen_write(out: Path, table: dict, rows: list[dict], methods: list[str], seen: dict, variants, n_frames: int,
                  seed: int, calibration: dict | None = None) -> None:
    from .metrics import BORDER_BAND_PX, DEPTH_EDGE_PX
    from .training import ERROR_BOUNDS_M

    calibration = calibration or {}
    write_bytes_atomic(out / "results.json", json.dumps({"task": "completion, unseen yardstick", "seen": seen,
                                                          "results": table, "calibration": calibration},
                                                         indent=1, default=float).encode())
    import io as _io

    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["source"])
    w.writeheader()
    w.writerows(rows)
    write_bytes_atomic(out / "per_frame.csv", buf.getvalue().encode())
    sources = [s for s in table if s != "all sources"] + ["all sources"]
    lines = ["## Completion on the unseen-frame yardstick", "",
             f"{n_frames} test frames, hole geometries {', '.join(variants)} (seed {seed}). Each cell: the mean "
             "per-frame hidden-pixel RMSE (m) and, in brackets, its ratio to OpenCV Telea on the same frames; "
             f"border = within {BORDER_BAND_PX} px of an edge, depth edge = within {DEPTH_EDGE_PX} px of a depth "
             "discontinuity of the reference. "
             "A source marked * was in the method's training data (seen).", ""]
    cols = [m for m in methods]
    for region in UNSEEN_REGIONS:
        lines += [f"### {region}, all hole geometries", "", "| source | " + " | ".join(cols) + " |",
                  "|---|" + "---|" * len(cols)]
        for s in sources:
            cells = []
            for m in cols:
                c = table.get(s, {}).get("all", {}).get(m, {}).get(region)
                mark = "*" if s in seen.get(m, []) else ""
                cells.append("-" if c is None else f"{c['rmse']:.3f} ({c['ratio_to_telea']:.3f}){mark}")
            lines.append(f"| {s} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["### hidden pixels by hole geometry (ratio to Telea)", "",
              "| source | geometry | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for s in sources:
        for var in variants:
            cells = []
            for m in cols:
                c = table.get(s, {}).get(var, {}).get(m, {}).get("hidden")
                cells.append("-" if c is None else f"{c['ratio_to_telea']:.3f}")
            lines.append(f"| {s} | {var} | " + " | ".join(cells) + " |")
    for m, by_src in calibration.items():
        cms = [f"{100 * b:g}cm" for b in ERROR_BOUNDS_M]
        lines += ["", f"### confidence of {m}: at each bound, the fills kept (their 90 % error bound at most "
                  "the bound, as --max-error keeps them) and, of those, the fraction whose true error is within it", "",
                  "| source | " + " | ".join(f"kept {c} | within {c}" for c in cms) + " |",
                  "|---|" + "---|" * (2 * len(cms))]
        for src in [x for x in by_src if x != "all sources"] + ["all sources"]:
            c = by_src[src]
            lines.append(f"| {src} | " + " | ".join(f"{c[f'kept_{k}']:.3f} | {c[f'within_{k}']:.3f}" for k in cms) + " |")
    write_bytes_atomic(out / "results.md", ("\n".join(lines) + "\n").encode())
