"""Frames per second of complete + refine through the Python API, on real frames.

    python benchmarks/realtime_fps.py [--data ../shared/data] [--weights realtime,default] [--backend torch,onnxruntime] [--frames 5] [--runs 20]

``rgbd-repair bench`` times the built-in rendered room; this script times ``Repairer.repair`` on
real 640x480 test frames of each source of ``index.csv`` (their hole fractions differ, and the
Telea fill's time grows with the holes), ``--frames`` per source, ``--runs`` timed calls each after
3 warm-up calls, and prints the median per source, weight set and backend (``--backend``: the
Repairer's, one or both), with the machine's matmul peak before and after (its speed changes by
up to 3x over a day here: read a table with its peak). Do not run it beside a training job.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rgbd_repair import Repairer
from rgbd_repair.evaluation.bench import measure_peak_gflops, test_frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="realtime,default")
    ap.add_argument("--backend", default="torch", help="comma-separated: torch, onnxruntime")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--runs", type=int, default=20)
    a = ap.parse_args()
    frames = test_frames(a.data, a.frames)
    print(f"complete + refine, Repairer.repair, 640x480, {torch.get_num_threads()} threads, "
          f"median of {a.runs} runs after 3 warm-up calls; matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    print("| weights | backend | source | frames | holes % | median ms | fps |")
    print("|---|---|---|---|---|---|---|")
    for name, backend in ((n, b) for n in a.weights.split(",") for b in a.backend.split(",")):
        rep = Repairer.from_pretrained(name, backend=backend)
        for src, lst in frames.items():
            if not lst:
                continue
            ts = []
            for rgb, depth in lst:
                for _ in range(3):
                    rep.repair(rgb, depth)
                for _ in range(a.runs):
                    t = time.perf_counter()
                    rep.repair(rgb, depth)
                    ts.append(time.perf_counter() - t)
            ms = 1e3 * float(np.median(ts))
            holes = 100 * float(np.mean([(d == 0).mean() for _, d in lst]))
            print(f"| {rep.name} | {backend} | {src} | {len(lst)} | {holes:.1f} | {ms:.1f} | {1e3 / ms:.1f} |")
    print(f"\nmatmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
