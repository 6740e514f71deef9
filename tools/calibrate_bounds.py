"""Per-camera-kind calibration of the error head's 90 % bound, fitted on the completion validation frames.

    python tools/calibrate_bounds.py --data ../shared/data [--weights default] [--json out.json]

The error head predicts each fill's 90th-percentile error from the frame alone; on some cameras it
is too cautious (on the D435's validation frames more than 90 % of fills fall within it) and on
others too bold. ``max_error`` M keeps the fills whose bound is at most M; what a user reads is
the fraction of the kept fills within M. Calibration per camera kind (rgbd_repair.core.cameras.Camera.kind)
of that rule: on the validation frames of guided completion (rgbd_repair.data.completion_frames:
never trained on, never test frames), with the validator's holes (the SPEC protocol, and the
yardstick's border and bands geometries), for each M of a grid (1 cm .. 1 m) the largest threshold
t(M) on the head's bound such that at least 92 % (``BOUND_TARGET``: the aim 90 %, and 2 points of margin for frames
not seen) of a kind's hidden pixels with bound <= t(M) are
within M of the truth; the knots (t(M), M), made increasing, from (0, 0), map a bound to the
calibrated one (rgbd_repair.pipeline.repairer.Repairer.calibrated_bound): ``max_error`` M then keeps what
t(M) keeps. Per-pixel bins (the 90th percentile of |error| in bins of the bound) changed little:
the head's bound is close to each bin's 90th percentile, and the kept fills of a bound M, most of
them with bounds well below M, are 95-98 % within M on the D435 and 89 % on structured light.
Sources map to kinds as rgbd_repair.data.SOURCE_KINDS says. Prints, per kind, the calibration at
2, 5, 10 and 20 cm before and after; the knots go into the weight set's ``settings`` as
``bound_calibration`` (registry.json).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--json", help="also write the knots and the calibration here")
    ap.add_argument("--samples", help="also write every kind's (|error|, bound) pairs here (.npz)")
    a = ap.parse_args()

    from rgbd_repair.data.sources import SOURCE_KINDS, FrameStore, completion_donors, completion_frames
    from rgbd_repair.pipeline.repairer import Repairer
    from rgbd_repair.pipeline.calibration import apply_bound_calibration, fit_bound_calibration
    from rgbd_repair.training.validators import CompletionValidator
    from rgbd_repair.training.adapt import bound_samples

    by_source, val_frames = completion_frames(a.data)
    donors = completion_donors({s: FrameStore(fs, False) for s, fs in by_source.items()})
    val = CompletionValidator(val_frames, donors, seed=1, variants=("border", "bands"))
    rep = Repairer.from_pretrained(a.weights, confidence=True, bound_calibration=None)
    unknown = sorted({key.split("@")[0] for key, *_ in val.items} - set(SOURCE_KINDS))
    if unknown:
        print(f"error: validation source {unknown[0]} has no camera kind in rgbd_repair.data.SOURCE_KINDS", file=sys.stderr)
        return 2
    err, bnd = collections.defaultdict(list), collections.defaultdict(list)
    for key, e, b in bound_samples(rep, val):
        kind = SOURCE_KINDS[key.split("@")[0]]
        err[kind].append(e)
        bnd[kind].append(b)
    if a.samples:
        np.savez_compressed(a.samples, **{f"{k}_{w}": np.concatenate(v[k]) for w, v in (("err", err), ("bound", bnd))
                                          for k in err})
    out, knots = {}, {}
    print("| camera kind | hidden pixels | bound | kept before | within | kept after | within |")
    print("|---|---|---|---|---|---|---|")
    for kind in sorted(err):
        e, b = np.concatenate(err[kind]), np.concatenate(bnd[kind])
        knots[kind] = fit_bound_calibration(e, b)
        cal = apply_bound_calibration(b, knots[kind])
        row = {"pixels": int(e.size), "knots": knots[kind]}
        for bound in (0.02, 0.05, 0.10, 0.20):
            cells = []
            for tag, x in (("before", b), ("after", cal)):
                kept = x <= bound
                row[f"kept_{bound * 100:g}cm_{tag}"] = float(kept.mean())
                row[f"within_{bound * 100:g}cm_{tag}"] = float((e[kept] <= bound).mean()) if kept.any() else float("nan")
                cells += [row[f"kept_{bound * 100:g}cm_{tag}"], row[f"within_{bound * 100:g}cm_{tag}"]]
            print(f"| {kind} | {e.size} | {bound * 100:g} cm | " + " | ".join(f"{c:.3f}" for c in cells) + " |")
        out[kind] = row
    print("\nbound_calibration: " + json.dumps({k: [[round(x, 5) for x in a] for a in v] for k, v in knots.items()}))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
