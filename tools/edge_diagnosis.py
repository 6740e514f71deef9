"""Where near the image edge a weight set's completion loses to OpenCV Telea: the squared error of
its fills against Telea's, pooled over the hidden pixels of the unseen-frame yardstick's frames and
hole geometries (as `rgbd-repair evaluate --protocol unseen` draws them, 8 frames, seed 0), by the
nearest image edge (top, bottom, left, right) and the distance to it (0-2, 2-4, 4-8, 8-16, 16-48 px;
"interior": 48 px or more). A diagnosis, not a score: pooled squared errors weigh the frames of
large errors most, where the yardstick averages per-frame RMSEs.

    python tools/edge_diagnosis.py WEIGHTS SOURCE SPLIT      e.g. realtime middlebury test
"""
from __future__ import annotations

import argparse

import numpy as np

from rgbd_repair.evaluation import COMPLETION_BASELINES, spread_frames, unseen_cases
from rgbd_repair.holes import HOLE_VARIANTS
from rgbd_repair.repairer import Repairer

BINS = (0, 2, 4, 8, 16, 48)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("source")
    ap.add_argument("split", nargs="?", default="test")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--limit", type=int, default=8)
    a = ap.parse_args()
    frames = spread_frames(a.data, a.split, [a.source], a.limit)
    rep = Repairer.from_pretrained(a.weights)
    telea = COMPLETION_BASELINES["opencv_telea"]
    acc: dict[tuple[str, int], np.ndarray] = {}
    for _, rgb, gt, hiddens in unseen_cases(a.data, frames, HOLE_VARIANTS):
        h, w = gt.shape
        yy, xx = np.mgrid[:h, :w]
        sides = {"top": yy, "bottom": h - 1 - yy, "left": xx, "right": w - 1 - xx}
        nearest_edge = np.minimum.reduce(list(sides.values()))
        for _, hidden in hiddens:
            raw = np.where(hidden, 0, gt).astype(np.float32)
            en = (rep.repair(rgb, raw).depth - gt) ** 2
            et = (telea(rgb, raw) - gt) ** 2
            regions = [(("interior", 0), hidden & (nearest_edge >= BINS[-1]))]
            for side, d in sides.items():
                for b in range(len(BINS) - 1):
                    regions.append(((side, b), hidden & (d == nearest_edge) & (d >= BINS[b]) & (d < BINS[b + 1])))
            for key, m in regions:
                acc.setdefault(key, np.zeros(3))[:] += [en[m].sum(), et[m].sum(), m.sum()]
    print(f"{a.weights} on {len(frames)} {a.source} {a.split} frames x {len(HOLE_VARIANTS)} hole geometries\n")
    print("| nearest edge | px from it | hidden pixels | squared error / Telea's | RMSE (m) | Telea's |\n|---|---|---|---|---|---|")
    for (side, b), (e_n, e_t, n) in sorted(acc.items()):
        if n:
            where = f"{BINS[-1]}+" if side == "interior" else f"{BINS[b]}-{BINS[b + 1]}"
            print(f"| {side} | {where} | {int(n)} | {e_n / e_t:.3f} | {np.sqrt(e_n / n):.4f} | {np.sqrt(e_t / n):.4f} |")


if __name__ == "__main__":
    main()
