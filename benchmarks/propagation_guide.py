"""What a completion network's propagation channel costs: ``initial_fill`` on a network's grid for each propagation fill, in the same minutes.

    python benchmarks/propagation_guide.py [--data ../shared/data] [--frames 2] [--step 2] [--runs 7]

``--frames`` real test frames a source (their own holes, and the same frames with a 300x400 hole
cut in the middle), every ``--step``-th pixel (the grid a step-``--step`` network reads: 320x240
for ``default``), then the worst-case inputs of ``rgbd_repair.bench.worst_case_frames``. For each
input the fills (``nearest+propagation``: solved exactly on every 4th grid pixel;
``nearest+fine_propagation``: on every 2nd) are called in turn, ``--runs`` times each after a
warm-up call, and the median is printed with the number of cells the exact solve is left with.
The matmul peak is printed before and after. Do not run it beside a training job.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rgbd_repair.baselines import GUIDE_LEVELS, initial_fill
from rgbd_repair.bench import measure_peak_gflops, test_frames, worst_case_frames


def free_cells(depth: np.ndarray, level: int) -> int:
    """The cells the exact solve of ``level`` works on: those without a measured pixel."""
    m = torch.from_numpy((depth > 0).astype(np.float32))[None, None]
    for _ in range(level):
        m = torch.nn.functional.avg_pool2d(m, 2, ceil_mode=True)
    return int((m == 0).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--step", type=int, default=2)
    ap.add_argument("--runs", type=int, default=7)
    a = ap.parse_args()
    inputs = []
    for source, frames in test_frames(a.data, a.frames).items():
        for i, (rgb, depth) in enumerate(frames):
            cut = depth.copy()
            cut[90:390, 120:520] = 0
            inputs += [(f"{source} {i}", rgb, depth), (f"{source} {i}, 300x400 hole", rgb, cut)]
    inputs += [(name, rgb, depth) for name, (rgb, depth) in worst_case_frames(640, 480).items()]
    fills = list(GUIDE_LEVELS)
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s, {torch.get_num_threads()} threads")
    print(f"the grid of a step-{a.step} network\n")
    print("| input | holes % | " + " | ".join(f"{f} ms (cells solved)" for f in fills) + " |")
    print("|---|---|" + "---|" * len(fills))
    totals = {f: [] for f in fills}
    for name, rgb, depth in inputs:
        g, c = np.ascontiguousarray(depth[:: a.step, :: a.step]), np.ascontiguousarray(rgb[:: a.step, :: a.step])
        for f in fills:
            initial_fill(g, f, c)
        ts = {f: [] for f in fills}
        for _ in range(a.runs):
            for f in fills:
                t = time.perf_counter()
                initial_fill(g, f, c)
                ts[f].append(time.perf_counter() - t)
        cells = [f"{1000 * np.median(ts[f]):.1f} ({free_cells(g, GUIDE_LEVELS[f])})" for f in fills]
        for f in fills:
            totals[f].append(np.median(ts[f]))
        print(f"| {name} | {100 * (depth <= 0).mean():.0f} | " + " | ".join(cells) + " |", flush=True)
    print("| median over inputs | | " + " | ".join(f"{1000 * np.median(totals[f]):.1f}" for f in fills) + " |")
    print(f"\nmatmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
