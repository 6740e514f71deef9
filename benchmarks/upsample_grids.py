"""Latency of guided super-resolution to 640x480 on both pixel grids, weight sets side by side.

    python benchmarks/upsample_grids.py [--weights default,FOLDER] [--data ../shared/data] [--runs 7]

Times ``Repairer.upsample`` on the rendered room, one real NYU-v2 test frame (where ``--data``
has it) and a worst case (uniform noise depth, random colour), x4 and x2, every s-th pixel
(``corner``) and center-grid input. The weight sets are timed interleaved (one call each in
turn), so a change of the machine's speed between them shows in both; the median and the fastest
of ``--runs`` calls after one warm-up call are printed, with the matmul peak before and after.
A folder of weight files carries no registry settings: its center-grid input is not mirror-averaged
(``sr_flip_average``), so it runs one pass where ``default`` runs two.
Do not run it beside a training job.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from rgbd_repair import Repairer
from rgbd_repair.evaluation.bench import measure_peak_gflops
from rgbd_repair.io.index import read_index
from rgbd_repair.core.sampling import downsample
from rgbd_repair.data.synthetic import demo_frame


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="default", help="comma-separated weight-set names or folders")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--scales", default="4,2")
    a = ap.parse_args()
    reps = {w: Repairer.from_pretrained(w) for w in a.weights.split(",")}
    demo = demo_frame(640, 480)
    frames = {"rendered room": (demo.rgb, demo.depth_true)}
    if Path(a.data, "index.csv").exists():
        f = read_index(a.data, "nyuv2", "test")[0]
        rgb, depth = f.load()
        frames["NYU-v2 test frame"] = (rgb[:480, :640], depth[:480, :640])
    rng = np.random.default_rng(0)
    frames["noise + random colour"] = (rng.integers(0, 256, (480, 640, 3)).astype(np.uint8),
                                       rng.uniform(0.3, 10.0, (480, 640)).astype(np.float32))
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    print("| frame | input | " + " | ".join(f"{w} median (fastest), ms" for w in reps) + " |")
    print("|---|---|" + "---|" * len(reps))
    for name, (rgb, depth) in frames.items():
        for s in (int(v) for v in a.scales.split(",")):
            for grid in ("corner", "center"):
                lr = np.ascontiguousarray(depth[::s, ::s]) if grid == "corner" else downsample(
                    depth, s, "bicubic", depth=True, grid="center")
                hr = rgb[: lr.shape[0] * s, : lr.shape[1] * s]
                times = {w: [] for w in reps}
                for r in reps.values():
                    r.upsample(hr, lr, s, grid=grid)
                for _ in range(a.runs):
                    for w, r in reps.items():
                        t0 = time.perf_counter()
                        r.upsample(hr, lr, s, grid=grid)
                        times[w].append(1000 * (time.perf_counter() - t0))
                cells = " | ".join(f"{np.median(t):.0f} ({min(t):.0f})" for t in times.values())
                print(f"| {name} | x{s} {grid} | {cells} |")
    print(f"\nmatmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
