"""Merge the results.json of several `rgbd-repair evaluate` runs (same frames, same seeded holes)
into one markdown table per source, for docs/RESULTS.md.

    python tools/results_table.py eval/completion_ours/results.json eval/completion_baselines/results.json \
        --metrics rmse_hidden,mae_hidden,rel_hidden,delta1_hidden,norm_mae_hidden,ms_per_frame

A result given as ``LABEL=path`` has its methods named ``LABEL METHOD`` (two runs of ``ours``
with different weights side by side). ``--ratio-to METHOD`` adds each row's RMSE divided by that
method's (``rmse_hidden`` or the first metric).
"""

from __future__ import annotations

import argparse
import json
import math


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("results", nargs="+")
    ap.add_argument("--metrics", required=True, help="comma-separated metric keys")
    ap.add_argument("--sources", help="comma-separated sources (default: all, in file order)")
    ap.add_argument("--ratio-to", help="a method: add the column 'RMSE / that method's'")
    a = ap.parse_args()
    merged: dict[str, dict[str, dict]] = {}
    for spec in a.results:
        label, path = spec.split("=", 1) if "=" in spec else ("", spec)
        res = json.load(open(path))["results"]
        for src, methods in res.items():
            for m, vals in methods.items():
                merged.setdefault(src, {}).setdefault(f"{label} {m}" if label else m, vals)
    keys = a.metrics.split(",")
    if a.ratio_to:
        key = "rmse_hidden" if "rmse_hidden" in keys else keys[0]
        for rows in merged.values():
            ref = rows.get(a.ratio_to, {}).get(key)
            for v in rows.values():
                v[f"{key} / {a.ratio_to}"] = v[key] / ref if ref else float("nan")
        keys = keys + [f"{key} / {a.ratio_to}"]
    sources = a.sources.split(",") if a.sources else list(merged)
    for src in sources:
        rows = merged.get(src, {})
        print(f"#### {src} ({next(iter(rows.values()))['frames'] if rows else 0} frames)\n")
        print("| method | " + " | ".join(keys) + " |")
        print("|---|" + "---|" * len(keys))
        for m, v in rows.items():
            cells = []
            for k in keys:
                x = v.get(k, float("nan"))
                cells.append("-" if x is None or (isinstance(x, float) and math.isnan(x)) else
                             (f"{x:.0f}" if k == "ms_per_frame" else f"{x:.4f}" if abs(x) < 10 else f"{x:.2f}"))
            print(f"| {m} | " + " | ".join(cells) + " |")
        print()


if __name__ == "__main__":
    main()
