"""What --temporal costs a frame: repair alone against TemporalRepairer (known poses), interleaved.

    python benchmarks/temporal_cost.py [--data ../shared/data] [--weights realtime] [--runs 10] [--refine-poses]

Consecutive 640x480 TUM fr1/xyz frames with their motion-capture poses (rgbd_repair.recordings):
for each pair (t-1, t) the Repairer repairs t alone, and a TemporalRepairer that has just seen t-1
repairs t (the warp of t-1's output, the seam and measurement checks, the blend; the pose and the
warped history run on a second, idle-priority thread during the repair); prints the medians, the part left after
the repair (``timings_ms["temporal"]``: the blend), the ratio, and the matmul peak before and after
(the machine's speed moves by up to 3x: compare only within one table). Odometry (no poses) is not
timed here: it is Open3D's RGB-D odometry, on top.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from rgbd_repair import Repairer
from rgbd_repair.evaluation.bench import measure_peak_gflops
from rgbd_repair.io.recordings.open import open_recording
from rgbd_repair.pipeline.temporal import TemporalRepairer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="realtime")
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--refine-poses", action="store_true", help="also time TemporalRepairer(refine_pose=True)")
    a = ap.parse_args()
    frames = [f for f in itertools.islice(open_recording(Path(a.data) / "tum_fr1_xyz"), 2 * a.pairs + 2)
              if f.pose is not None]
    pairs = list(zip(frames, frames[1:]))[: a.pairs]
    print(f"matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    rep = Repairer.from_pretrained(a.weights)
    seq = TemporalRepairer(rep)
    seqr = TemporalRepairer(rep, refine_pose=True) if a.refine_poses else None
    alone, temporal, part, refined = [], [], [], []
    inline = normal = 0
    for prev, f in pairs:
        rep.repair(f.rgb, f.depth)  # warm
        for _ in range(a.runs):
            t = time.perf_counter()
            rep.repair(f.rgb, f.depth)
            alone.append(1e3 * (time.perf_counter() - t))
            seq.reset()
            seq.repair(prev.rgb, prev.depth, prev.intrinsics, prev.pose)
            before, before_n = seq.stats["history_inline"], seq.stats["history_normal"]
            t = time.perf_counter()
            res = seq.repair(f.rgb, f.depth, f.intrinsics, f.pose)
            temporal.append(1e3 * (time.perf_counter() - t))
            part.append(res.timings_ms["temporal"])
            inline += seq.stats["history_inline"] - before
            normal += seq.stats["history_normal"] - before_n
            if seqr is not None:
                seqr.reset()
                seqr.repair(prev.rgb, prev.depth, prev.intrinsics, prev.pose)
                t = time.perf_counter()
                seqr.repair(f.rgb, f.depth, f.intrinsics, f.pose)
                refined.append(1e3 * (time.perf_counter() - t))
    w, c, p = np.median(alone), np.median(temporal), np.median(part)
    print(f"| weights | repair alone (ms) | with --temporal (ms) | after the repair (ms) | ratio |\n|---|---|---|---|---|")
    print(f"| {a.weights} | {w:.1f} | {c:.1f} | {p:.1f} | {c / w:.2f} |")
    if refined:
        print(f"\nwith --temporal --refine-poses (Open3D odometry a frame): {np.median(refined):.1f} ms ({np.median(refined) / w:.2f}x)")
    print(f"\n{len(pairs)} TUM pairs x {a.runs} runs, 640x480; history computed on the frame's own thread (the "
          f"idle-priority one starved): {inline} of {len(temporal)} frames, on the normal-priority one (after "
          f"starving on most recent frames): {normal}; "
          f"matmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
