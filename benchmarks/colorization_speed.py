"""How many times faster `default`'s complete + refine is than the colorization fill, on real frames.

    python benchmarks/colorization_speed.py [--data ../shared/data] [--weights default] [--runs 5]

One test frame with holes of each source of ``index.csv`` (colour the depth's size): the Repairer's
``repair`` (median of ``--runs`` calls before and ``--runs`` after, 2 warm-up calls) and one call of
``baselines.colorization_fill`` between them, so both are read in the same minutes; prints a row per
frame, the ratio of the means, and the machine's matmul peak before and after. Do not run it beside
a training job.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rgbd_repair import Repairer
from rgbd_repair.classical.fills import colorization_fill
from rgbd_repair.evaluation.bench import measure_peak_gflops
from rgbd_repair.io.depth import read_depth
from rgbd_repair.io.index import read_index
from rgbd_repair.io.images import read_rgb


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    rep = Repairer.from_pretrained(a.weights)
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    print(f"| source | frame | holes % | {rep.name} ms | colorization s | ratio |")
    print("|---|---|---|---|---|---|")
    seen, ours, theirs = set(), [], []
    for f in read_index(a.data, split="test"):
        if f.source in seen:
            continue
        rgb, depth = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
        if rgb.shape[:2] != depth.shape or (depth == 0).mean() < 0.01:  # dense references have no holes
            continue
        seen.add(f.source)

        def timed() -> list[float]:
            ts = []
            for _ in range(a.runs):
                t = time.perf_counter()
                rep.repair(rgb, depth)
                ts.append(time.perf_counter() - t)
            return ts

        for _ in range(2):
            rep.repair(rgb, depth)
        ts = timed()
        t = time.perf_counter()
        colorization_fill(rgb, depth)
        tc = time.perf_counter() - t
        ms = float(np.median(ts + timed()))
        ours.append(ms)
        theirs.append(tc)
        print(f"| {f.source} | {f.frame} | {100 * (depth == 0).mean():.1f} | {1e3 * ms:.0f} | {tc:.1f} | {tc / ms:.0f}x |")
    print(f"\nmean {1e3 * np.mean(ours):.0f} ms against {np.mean(theirs):.1f} s: {np.mean(theirs) / np.mean(ours):.0f}x")
    print(f"matmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
