"""Score completion weights on guided completion's validation frames (held-out train-split
frames of NYU-v2, RGB-D-D, 7-Scenes and the RealSense D435, fixed holes: see
``rgbd_repair.training.CompletionValidator``) through the Repairer, at one or more completion
scales and, with ``--refine``, followed by the joint bilateral refiner of each window (0: the
completion alone), beside OpenCV Telea and the nearest valid pixel. This is where weights and
settings are chosen; the test splits are only for the final tables.

    python tools/validate_completion.py --weights runs/completion_guided/best.safetensors \
        --completion-scale 1 2 4 [--refine 0 3 5] [--flip] [--half-size] [--zoom 2] [--data ../shared/data] [--json out.json]

``--half-size`` scores the same frames at half their size (colour area-averaged, depth every 2nd
pixel, holes drawn at that size): the path of frames smaller than 640x480 (docs/METHOD.md, 21).
``--zoom Z`` also scores each frame's centre magnified Z times (a narrow-field camera,
``rgbd_repair.data.zoom_frame``), reported apart (``zoom_ratio_to_telea``), never in the key.
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from rgbd_repair import Repairer
from rgbd_repair.classical.fills import nearest_fill
from rgbd_repair.data.sources import HOLE_SOURCES, FrameStore, completion_donors, completion_frames
from rgbd_repair.nn.completion import Refiner
from rgbd_repair.training.validators import CompletionValidator


def _np(t):
    a = t[0].numpy()
    return a[0] if a.shape[0] == 1 else np.ascontiguousarray(a.transpose(1, 2, 0).round().astype(np.uint8))


class HalfSize:
    """A validation frame at half its size (colour area-averaged, depth every 2nd pixel)."""

    def __init__(self, frame) -> None:
        self.frame, self.source = frame, frame.source

    def load(self):
        rgb, ref = self.frame.load()
        h, w = ref.shape[0] // 2, ref.shape[1] // 2
        return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA), np.ascontiguousarray(ref[::2, ::2][:h, :w])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", required=True, help="a weight set name, .safetensors file or folder")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--completion-scale", type=int, nargs="+", default=[1])
    ap.add_argument("--refine", type=int, nargs="+", default=[0],
                    help="refiner windows to follow the completion with (0: completion alone)")
    ap.add_argument("--flip", action="store_true", help="also score each setting with flip_average")
    ap.add_argument("--half-size", action="store_true", help="score the frames at half their size")
    ap.add_argument("--zoom", type=float, default=0.0, help="also score the frames magnified this much, apart")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    train, val = completion_frames(a.data)
    own = {s: FrameStore(fs) for s, fs in train.items() if s in HOLE_SOURCES}
    validator = CompletionValidator([HalfSize(f) for f in val] if a.half_size else val, completion_donors(own), zoom=a.zoom)
    results = {"nearest": validator.score(lambda d, m, rgb, b: nearest_fill(None, _np(d)))}
    net = Repairer.from_pretrained(a.weights).modules["completion"]
    settings = [(s, win, flip) for s in a.completion_scale for win in a.refine
                for flip in ([False, True] if a.flip else [False])]
    for s, win, flip in settings:
        rep = Repairer(net, refiner=Refiner(window=win) if win else None, completion_scale=s, flip_average=flip)
        name, run = (f"ours_scale{s}_refine{win}", rep.repair) if win else (f"ours_scale{s}", rep.complete)
        name += "_flip" if flip else ""
        t = time.perf_counter()
        results[name] = validator.score(lambda d, m, rgb, b: run(_np(rgb), _np(d)).depth)
        results[name]["s_per_frame"] = (time.perf_counter() - t) / len(val)
    sources = sorted({k[: -len("_rmse_m")] for k in results["nearest"] if k.endswith("_rmse_m") and "@" not in k})
    print(f"{len(val)} validation frames; hidden-pixel RMSE (m), mean over frames\n")
    print("| method | " + " | ".join(sources) + " | mean ratio to Telea |")
    print("|---|" + "---|" * (len(sources) + 1))
    telea = results["nearest"]
    print("| opencv_telea | " + " | ".join(f"{telea[f'{s}_telea_m']:.4f}" for s in sources) + " | 1.000 |")
    for name, r in results.items():
        print(f"| {name} | " + " | ".join(f"{r[f'{s}_rmse_m']:.4f}" for s in sources) + f" | {r['ratio_to_telea']:.3f} |")
    if a.zoom:
        print(f"\nmagnified {a.zoom:g}x (apart from the key): ratio to Telea")
        for name, r in results.items():
            per = ", ".join(f"{s} {r[f'{s}@zoom_rmse_m'] / r[f'{s}@zoom_telea_m']:.3f}" for s in sources)
            print(f"| {name} | {r['zoom_ratio_to_telea']:.3f} | {per} |")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
