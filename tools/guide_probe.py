"""How good a network's propagation channel is as a fill of its own, by the level it is solved on.

    python tools/guide_probe.py [--data ../shared/data] [--every 2] [--step 2]

On guided completion's validation frames (every ``--every``-th of the 121, under the protocol's
holes and the shift8, border and bands geometries of ``CompletionValidator``; never test
frames), ``baselines.colour_propagation`` of every ``--step``-th pixel (the grid a step-2 network
reads) at each level and number of sweeps, interpolated bilinearly back to the frame, is scored
as a fill: hidden-pixel RMSE against OpenCV Telea's (the validator's key) and on the border band,
beside the nearest fill and the full-resolution ``propagation`` (level 2, 10 sweeps). The median
and largest time of each are printed too; they are only indicative (one call each, beside the
scoring).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from rgbd_repair.baselines import colour_propagation, nearest_fill
from rgbd_repair.data import HOLE_SOURCES, FrameStore, completion_donors, completion_frames
from rgbd_repair.training import CompletionValidator

SETTINGS = [(2, 0), (2, 5), (2, 10), (1, 0), (1, 5), (3, 10)]  # (level, sweeps) on the grid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--step", type=int, default=2)
    a = ap.parse_args()
    train, val = completion_frames(a.data)
    own = {s: FrameStore(fs) for s, fs in train.items() if s in HOLE_SOURCES}
    validator = CompletionValidator(val[:: a.every], completion_donors(own), variants=("shift8", "border", "bands"))

    def guide(level, sweeps, step):
        """The propagation of every ``step``-th pixel as a fill, and the list its call times go to."""
        times: list[float] = []

        def fn(d, m, rgb, b):
            depth = d[0, 0].numpy()
            colour = np.ascontiguousarray(rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8))
            g, c = np.ascontiguousarray(depth[::step, ::step]), np.ascontiguousarray(colour[::step, ::step])
            t = time.perf_counter()
            p = colour_propagation(c, g, level=level, sweeps=sweeps)
            times.append(time.perf_counter() - t)
            if step > 1:
                p = cv2.resize(p, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_LINEAR)
            return np.where(depth > 0, depth, p)
        return fn, times

    fills = [("nearest", (lambda d, m, rgb, b: nearest_fill(None, d[0, 0].numpy()), [0.0]))]
    fills += [(f"grid level {lv}, {sw} sweeps", guide(lv, sw, a.step)) for lv, sw in SETTINGS]
    fills.append(("full resolution level 2, 10 sweeps (propagation)", guide(2, 10, 1)))
    print(f"{len(validator.items)} validation cases; the grid of a step-{a.step} network\n")
    print("| fill | ratio to Telea | border | median ms | largest ms |")
    print("|---|---|---|---|---|")
    for name, (fn, ts) in fills:
        r = validator.score(fn)
        print(f"| {name} | {r['ratio_to_telea']:.4f} | {r.get('border_ratio_to_telea', float('nan')):.4f} | "
              f"{1000 * np.median(ts):.1f} | {1000 * np.max(ts):.1f} |", flush=True)


if __name__ == "__main__":
    main()
