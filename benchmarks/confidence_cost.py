"""What the error head costs: complete + refine with and without the confidence, interleaved.

    python benchmarks/confidence_cost.py [--data ../shared/data] [--weights default] [--runs 10]

Two Repairers of the set, ``confidence=False`` and ``confidence=True`` (the error head and the
distance transform it reads), called in turn on 2 real 640x480 frames of four sensors with holes;
prints the median of each, the ratio, and the matmul peak before and after (the machine's speed
moves by up to 3x: compare only within one table).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rgbd_repair import Repairer
from rgbd_repair.evaluation.bench import measure_peak_gflops, test_frames

SOURCES = ("tum_fr1_xyz", "sun3d", "redwood", "realsense_d435")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--runs", type=int, default=10)
    a = ap.parse_args()
    frames = test_frames(a.data, 2, sources=SOURCES)
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    reps = {"without": Repairer.from_pretrained(a.weights, confidence=False),
            "with": Repairer.from_pretrained(a.weights, confidence=True)}
    print(f"| source | without (ms) | with the confidence (ms) | ratio |\n|---|---|---|---|")
    for src, fs in frames.items():
        times = {k: [] for k in reps}
        for rgb, d in fs:
            for rep in reps.values():
                rep.repair(rgb, d)  # warm
            for _ in range(a.runs):
                for k, rep in reps.items():
                    t = time.perf_counter()
                    rep.repair(rgb, d)
                    times[k].append(1e3 * (time.perf_counter() - t))
        w, c = np.median(times["without"]), np.median(times["with"])
        print(f"| {src} | {w:.0f} | {c:.0f} | {c / w:.2f} |")
    print(f"\nmatmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
