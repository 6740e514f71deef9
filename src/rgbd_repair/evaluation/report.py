"""The evaluation's files: tables, histograms, panels."""

from __future__ import annotations

import csv
import io as _io
import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # the object API: no pyplot state, no display backend

from ..core.files import write_bytes_atomic
from ..io.images import write_rgb
from ..viz.preview import (
    _fit_height,
    _titled,
    colorbar,
    colorize,
    depth_range,
    error_panel,
)
from .metrics import summarise

PANEL_FRAMES = 3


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
    fig = Figure(figsize=(7, 4), dpi=110)
    ax = fig.subplots()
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
    tmp.replace(path)


def _panel(path: Path, rgb, raw, gt, outputs: dict[str, np.ndarray], scored: np.ndarray) -> None:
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

    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(per_frame)
    write_bytes_atomic(out / "per_frame.csv", buf.getvalue().encode())
    _write_md(out / "results.md", f"{task} results", table, md_metrics, notes)
    _histogram(out / "error_histogram.png", {m: np.concatenate(v) if v else np.zeros(0) for m, v in errors.items()}, xlabel)
