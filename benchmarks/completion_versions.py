"""Complete + refine of a weight set against the same set with another completion file, in the same minutes.

    python benchmarks/completion_versions.py --against OLD.safetensors [--weights default] [--data ../shared/data] [--frames 2] [--runs 10]

Both Repairers are built from the set's registry entry (refiner, settings, every other module
the same); only the completion network differs. Calls are interleaved (one of each in turn) on
``--frames`` real 640x480 test frames a source, and the median of ``--runs`` calls each is
printed per source, then the worst-case inputs of ``rgbd_repair.evaluation.bench.worst_case_frames`` (noise
with random colour, 90 % holes, one measured pixel), with the matmul peak before and after. Do not run it beside a training job.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rgbd_repair import Repairer
from rgbd_repair.evaluation.bench import measure_peak_gflops, test_frames, worst_case_frames
from rgbd_repair.nn.weights import load_module


def build(name: str, completion: str | None = None) -> Repairer:
    """The weight set ``name`` as ``Repairer.from_pretrained`` builds it, its completion network
    replaced by the file ``completion`` when given (before any call builds its runner)."""
    rep = Repairer.from_pretrained(name)
    if completion:
        rep.modules["completion"] = load_module(completion)
    return rep


def interleaved(reps: dict[str, Repairer], rgb: np.ndarray, depth: np.ndarray, runs: int, warm: int = 3) -> dict[str, list[float]]:
    for r in reps.values():
        for _ in range(warm):
            r.repair(rgb, depth)
    ts: dict[str, list[float]] = {k: [] for k in reps}
    for _ in range(runs):
        for k, r in reps.items():
            t = time.perf_counter()
            r.repair(rgb, depth)
            ts[k].append(time.perf_counter() - t)
    return ts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", required=True, help="the other completion .safetensors file")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--runs", type=int, default=10)
    a = ap.parse_args()
    frames = test_frames(a.data, a.frames)
    reps = {"against": build(a.weights, a.against), "set": build(a.weights)}
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s, {torch.get_num_threads()} threads\n")
    print(f"| input | holes % | {a.against} ms | {a.weights} ms | ratio |")
    print("|---|---|---|---|---|")
    worst = worst_case_frames(640, 480)
    cases = list(frames.items()) + [(f"worst case: {k}", [v]) for k, v in worst.items() if k != "typical"]
    for label, lst in cases:
        ts: dict[str, list[float]] = {k: [] for k in reps}
        for rgb, depth in lst:
            for k, v in interleaved(reps, rgb, depth, a.runs).items():
                ts[k] += v
        old, new = (1e3 * float(np.median(ts[k])) for k in ("against", "set"))
        holes = 100 * float(np.mean([(d <= 0).mean() for _, d in lst]))
        print(f"| {label} | {holes:.1f} | {old:.1f} | {new:.1f} | {new / old:.2f} |", flush=True)
    print(f"\nmatmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
