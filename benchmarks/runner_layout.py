"""The PyTorch runner's channels-last weights against the contiguous layout, interleaved in one process.

    python benchmarks/runner_layout.py [--data ../shared/data] [--weights realtime,default] [--runs 10]

Two Repairers of each weight set: one as shipped (its runner lays the convolution weights out
channels-last) and one whose networks are put back to the contiguous layout after their runner
was made (what the runner did before). Complete + refine on 2 real 640x480 frames of four sensors
with holes, and x4 super-resolution to 640x480 on both pixel grids (NYU-v2 frames), the two
Repairers called in turn; prints the median of each and the speed-up, with the matmul peak.
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
import torch

from rgbd_repair import Repairer
from rgbd_repair.evaluation.bench import measure_peak_gflops, test_frames

SOURCES = ("tum_fr1_xyz", "sun3d", "redwood", "realsense_d435")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="realtime,default")
    ap.add_argument("--runs", type=int, default=10)
    a = ap.parse_args()
    frames = collections.defaultdict(list, test_frames(a.data, 2, sources=(*SOURCES, "nyuv2")))
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    print("| weights | call | contiguous ms | channels-last ms | speed-up |")
    print("|---|---|---|---|---|")
    for name in a.weights.split(","):
        new, old = Repairer.from_pretrained(name), Repairer.from_pretrained(name)
        calls = {f"complete + refine, {src}": [lambda rep, rgb=rgb, d=d: rep.repair(rgb, d) for rgb, d in frames[src]]
                 for src in SOURCES}
        for grid, off in (("center", 2), ("corner", 0)):
            calls[f"upsample x4 {grid} to 640x480"] = [
                lambda rep, rgb=rgb, d=d, off=off, grid=grid: rep.upsample(rgb, np.ascontiguousarray(d[off::4, off::4]), 4, grid=grid)
                for rgb, d in frames["nyuv2"]]
        for fns in calls.values():  # every runner made (and its weights re-laid out) before timing
            for fn in fns:
                fn(new), fn(old)
        for m in old.modules.values():
            m.to(memory_format=torch.contiguous_format)
        for what, fns in calls.items():
            ts = {"old": [], "new": []}
            for _ in range(a.runs):
                for fn in fns:
                    for tag, rep in (("old", old), ("new", new)):
                        t = time.perf_counter()
                        fn(rep)
                        ts[tag].append(time.perf_counter() - t)
            o, w = 1e3 * np.median(ts["old"]), 1e3 * np.median(ts["new"])
            print(f"| {name} | {what} | {o:.1f} | {w:.1f} | {o / w:.2f}x |", flush=True)
    print(f"\nmatmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
