"""A probe, nothing shipped: the pixel mean of a network's repair and the classical colour propagation on the unseen yardstick.

    python tools/blend_probe.py --data ../shared/data --limit 8 --out eval/blend_folds \
        --fold-weights tof_stereo=runs/completion_fold_tof_stereo_propagation/best.safetensors \
        --fold-weights structured_light=runs/completion_fold_structured_light_propagation/best.safetensors
    python tools/blend_probe.py --data ../shared/data --limit 8 --weights default --out eval/blend_default

Each method of the yardstick (``rgbd_repair.evaluation.evaluate_unseen``: the weight sets and the fold
networks) is scored as it ships and, beside it, as ``<method>_blend<W>``: ``W`` times its repair plus
``1 - W`` times ``rgbd_repair.classical.propagation.colour_propagation`` of the same input, for each ``--weight W``
(default 0.5 only: fixed beforehand, never chosen on these test frames). The classical propagation
is scored too. Measured pixels are the same in both, so the blend changes the fills only.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--out", required=True)
    ap.add_argument("--limit", type=int, default=8)
    ap.add_argument("--weights", default="", help="comma-separated weight sets (default: none, the fold networks only)")
    ap.add_argument("--fold-weights", action="append", default=[], metavar="FOLD=FILE")
    ap.add_argument("--weight", type=float, action="append", help="the network's share (repeatable; default 0.5)")
    a = ap.parse_args()

    from rgbd_repair.evaluation import unseen as ev
    from rgbd_repair.classical.propagation import colour_propagation

    shares = a.weight or [0.5]
    methods = ev._unseen_methods

    def with_blends(weights, fold_weights, backend, sources):
        fns, seen = methods(weights, fold_weights, backend, sources)
        for m, f in list(fns.items()):
            for w in shares:
                def blend(rgb, d, source, f=f, w=w):
                    p = f(rgb, d, source)
                    p = p[0] if isinstance(p, tuple) else p
                    return (w * p + (1 - w) * colour_propagation(rgb, d)).astype(np.float32)
                fns[f"{m}_blend{round(100 * w)}"] = blend
                seen[f"{m}_blend{round(100 * w)}"] = seen[m]
        return fns, seen

    ev._unseen_methods = with_blends
    folds = dict(kv.split("=", 1) for kv in a.fold_weights) or None
    ev.evaluate_unseen(a.data, a.out, weights=[w for w in a.weights.split(",") if w], fold_weights=folds,
                       methods=["propagation"], limit=a.limit)
    print(f"wrote {a.out}/results.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
