"""The unseen-frame yardstick: hole geometries outside training, border band and depth edges apart."""

from __future__ import annotations

import csv
import io as _io
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..classical.fills import COMPLETION_BASELINES
from ..core.errors import RgbdError
from ..core.files import write_bytes_atomic
from ..data.holes import HOLE_VARIANTS, fit_mask, variant_holes
from ..data.sources import COMPLETION_FOLDS, COMPLETION_TRAIN, SOURCE_KINDS, fold_of
from ..nn.weights import load_module
from ..pipeline.repairer import Repairer
from .metrics import BORDER_BAND_PX, DEPTH_EDGE_PX, ERROR_BOUNDS_M, border_band, depth_edges, error_calibration, near
from .protocols import _hole_donors, spread_frames, task_sources

UNSEEN_REGIONS = ("hidden", "border", "interior", "depth_edge")


UNSEEN_MIN_PIXELS = 50  # a frame enters a region's mean only with at least this many hidden pixels there


def _unseen_methods(weights: list[str], fold_weights: dict[str, str] | None, backend: str, sources) -> tuple[dict, dict]:
    """``(methods, seen)``: each shipped set as ``repair`` runs it (complete + refine), and with
    ``fold_weights`` (fold -> completion file that never trained on that fold) ``<set>_folds``:
    each source repaired by the network of its fold, with the set's refiner and settings.
    ``seen[method]`` lists the sources whose train split the method's network trained on."""


    fns, seen = {}, {}
    for w in weights:
        rep = Repairer.from_pretrained(w, backend=backend)
        if rep.judged and not rep.confidence:  # its confidence (error head or fill mixer), to read its calibration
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
        # the first set's refiner, settings and fill mixer around each fold's network (a weight
        # folder with a mixer measures that mixer over the fold networks)
        recipe = weights[0] if weights else "default"
        label = recipe if recipe in ("default", "realtime", "paper") else Path(recipe).name
        outer = Repairer.from_pretrained(recipe, backend=backend)
        reps = {fold: outer.with_completion(load_module(path)) for fold, path in fold_weights.items()}
        fns[f"{label}_folds"] = lambda rgb, d, source: _with_error(reps[fold_of(source)].repair(rgb, d))
        seen[f"{label}_folds"] = []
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
    of ``variants`` (:data:`rgbd_repair.data.holes.HOLE_VARIANTS`: the SPEC's protocol, shifts up to 8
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
    calibration = calibration or {}
    write_bytes_atomic(out / "results.json", json.dumps({"task": "completion, unseen yardstick", "seen": seen,
                                                          "results": table, "calibration": calibration},
                                                         indent=1, default=float).encode())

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
