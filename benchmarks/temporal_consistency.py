"""Temporal consistency of the fills: how much a filled pixel disagrees with the previous frame's
output re-projected into it with the known camera poses (issue 31, item 2).

For consecutive shared frames (t-1, t) of a sequence with poses (TUM fr1/xyz: every 10th associated
pair, motion-capture poses, the nearest trajectory sample within 20 ms of the frame's depth time
stamp; 7-Scenes redkitchen: every 6th frame, the depth camera's KinectFusion pose), both frames are
repaired with each method, frame t-1's output is forward-warped into frame t
(rgbd_repair.core.geometry.reproject_depth: z-buffer, nearest surface wins, depth in frame t's camera),
and the absolute difference to frame t's output is taken over
  (a) the pixels filled in frame t (its own missing pixels: depth 0 in the input), and
  (b) frame t's measured pixels (the floor: pose error, sensor noise, warping),
only where the re-projection has a value. Each figure is the median over the pixels of a pair,
then the mean over pairs, in centimetres. The `measured (raw)` row compares the raw frames on
pixels measured in both (the sensor's own floor, the same for every method).

Frames and poses come through rgbd_repair.recordings.open_recording (the shared TUM folder's rgb/
and depth/ with groundtruth.txt; the 7-Scenes folder's rgb/ depth/ pose/), cross-checked against
index.csv. 7-Scenes colour is not registered to its depth; the colour-guided networks get it as it
is (what a user of that dataset has). Usage:

    OMP_NUM_THREADS=1 python benchmarks/temporal_consistency.py --data ../shared/data \\
        --source tum_fr1_xyz --limit 20 [--methods telea,default,default+temporal] [--holes protocol] [--json out.json]

`NAME+temporal` repairs the frames in order with rgbd_repair.pipeline.temporal.TemporalRepairer (the previous
output re-projected with the poses starts each frame's fill); `NAME+temporal+refine` with the poses'
frame-to-frame motion refined by Open3D's RGB-D odometry (`--refine-poses`), which also adds the raw
floor under refined poses. Every consistency figure is measured with the given poses.
`--holes protocol` also hides the SPEC's evaluation holes in every frame (seeded by the frame's
place) and reports the hidden pixels' RMSE against the measured depth.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

METHODS = ("telea", "nearest", "default", "realtime", "default+temporal", "realtime+temporal",
           "default+temporal+refine", "realtime+temporal+refine")
LABELS = {"telea": "OpenCV Telea", "nearest": "nearest", "default": "default", "realtime": "realtime",
          "default+temporal": "default --temporal", "realtime+temporal": "realtime --temporal",
          "default+temporal+refine": "default --temporal --refine-poses",
          "realtime+temporal+refine": "realtime --temporal --refine-poses"}
SOURCES = ("tum_fr1_xyz", "7scenes_redkitchen")


def _index_rows(data: Path, source: str) -> list[dict]:
    index = data / "index.csv"
    if not index.is_file():
        return []
    with open(index, newline="") as f:
        return [r for r in csv.DictReader(f) if r["source"] == source]


def _method(name: str):
    """``fn(frame, depth) -> (output depth, filled mask)``, called on the frames in order."""
    from rgbd_repair.classical import fills as baselines

    if name in ("telea", "nearest"):
        fn = baselines.inpaint_telea if name == "telea" else baselines.nearest_fill

        def run(f, depth):
            out = fn(f.rgb, depth).astype(np.float32)
            return out, (depth <= 0) & (out > 0)
        return run
    from rgbd_repair.pipeline.repairer import Repairer

    weights, _, temporal = name.partition("+")
    rep = Repairer.from_pretrained(weights)
    if temporal:
        from rgbd_repair.pipeline.temporal import TemporalRepairer

        seq = TemporalRepairer(rep, refine_pose=temporal == "temporal+refine")

        def run(f, depth):
            res = seq.repair(f.rgb, depth, f.intrinsics, f.pose)
            return res.depth, res.filled
        return run

    def run(f, depth):
        res = rep.repair(f.rgb, depth)
        return res.depth, res.filled
    return run


def _median_abs(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float | None:
    return float(np.median(np.abs(a[mask] - b[mask]))) if mask.any() else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--source", default="tum_fr1_xyz", choices=SOURCES)
    ap.add_argument("--limit", type=int, default=20, help="the first N consecutive pairs (default 20; 0: all)")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated, of {', '.join(METHODS)}")
    ap.add_argument("--holes", default="own", choices=("own", "protocol"),
                    help="own: each frame's own missing pixels are the fills compared; protocol: the SPEC's "
                         "evaluation holes (the frame's own hole map shrunk, shifted, dilated, grown back; seeded by "
                         "the frame's place) are hidden as well, and the hidden pixels' RMSE is reported")
    ap.add_argument("--json", help="also write the table (and per-pair figures) as JSON here")
    args = ap.parse_args()

    from rgbd_repair.core.errors import RgbdError
    from rgbd_repair.core.geometry import reproject_depth
    from rgbd_repair.io.recordings.open import open_recording

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        print(f"error: unknown method(s) {', '.join(bad) or '(none given)'}; choose from {', '.join(METHODS)}",
              file=sys.stderr)
        return 2
    data = Path(args.data)
    root = data / args.source
    if not root.is_dir():
        print(f"skipped: {root} not found (give --data ../shared/data)", file=sys.stderr)
        return 0
    try:
        frames = list(itertools.islice(open_recording(root), args.limit + 1 if args.limit > 0 else None))
    except RgbdError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = _index_rows(data, args.source)
    if rows:  # the recording reader's frames and intrinsics must be index.csv's
        by_name = {r["frame"]: r for r in rows}
        for f in frames:
            r = by_name.get(f.name)
            if r is None:
                print(f"error: frame {f.name} of {root} is not in index.csv; the shared folder and its index disagree",
                      file=sys.stderr)
                return 2
            k = tuple(float(r[c]) for c in ("fx", "fy", "cx", "cy"))
            if not np.allclose(k, (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy)):
                print(f"error: {f.name}: intrinsics {f.intrinsics} differ from index.csv's {k}", file=sys.stderr)
                return 2
    no_pose = [f.name for f in frames if f.pose is None]
    if no_pose:
        print(f"note: {len(no_pose)} frame(s) without a pose (no trajectory sample within 20 ms) skipped: "
              f"{', '.join(no_pose[:5])}", file=sys.stderr)
    pairs = [(a, b) for a, b in zip(frames, frames[1:]) if a.pose is not None and b.pose is not None]
    if not pairs:
        print(f"error: no consecutive frame pair with poses in {root}", file=sys.stderr)
        return 2

    # the sensor's own floor: raw frame t-1 warped into t, on pixels measured in t
    raw_rows = []
    for a, b in pairs:
        warped = reproject_depth(a.depth, a.intrinsics, a.pose, b.intrinsics, b.pose, b.depth.shape)
        raw_rows.append(_median_abs(warped, b.depth, (warped > 0) & (b.depth > 0)))

    inputs = {}
    for f in frames:
        d = f.depth
        if args.holes == "protocol":
            from rgbd_repair.data.holes import evaluation_holes

            d = np.where(evaluation_holes(d <= 0, np.random.default_rng(1000 + f.index)), 0.0, d).astype(np.float32)
        inputs[f.index] = d

    table, per_pair = [], {}
    for name in methods:
        t0 = time.time()
        fn = _method(name)
        outs, hid_se, hid_n = {}, 0.0, 0
        for f in frames:
            if f.pose is not None:
                outs[f.index] = fn(f, inputs[f.index])
                hidden = (f.depth > 0) & (inputs[f.index] <= 0)
                if hidden.any():
                    hid_se += float(((outs[f.index][0][hidden] - f.depth[hidden]) ** 2).sum())
                    hid_n += int(hidden.sum())
        fills, meas, fill_px, meas_px = [], [], [], []
        for a, b in pairs:
            (da, _), (db, filled_b) = outs[a.index], outs[b.index]
            warped = reproject_depth(da, a.intrinsics, a.pose, b.intrinsics, b.pose, db.shape)
            have = (warped > 0) & (db > 0)
            mf, mm = have & filled_b, have & (inputs[b.index] > 0)
            fills.append(_median_abs(warped, db, mf))
            meas.append(_median_abs(warped, db, mm))
            fill_px.append(int(mf.sum()))
            meas_px.append(int(mm.sum()))
        f_ok = [x for x in fills if x is not None]
        m_ok = [x for x in meas if x is not None]
        row = {"method": LABELS[name], "filled_cm": 100 * float(np.mean(f_ok)) if f_ok else None,
               "measured_cm": 100 * float(np.mean(m_ok)) if m_ok else None,
               "pairs_with_fills": len(f_ok), "filled_px_per_pair": float(np.mean(fill_px)),
               "measured_px_per_pair": float(np.mean(meas_px)), "seconds": round(time.time() - t0, 1),
               "hidden_rmse_m": float(np.sqrt(hid_se / hid_n)) if hid_n else None}
        table.append(row)
        per_pair[name] = {"filled_m": fills, "measured_m": meas}
        fc = "-" if row["filled_cm"] is None else f"{row['filled_cm']:.2f}"
        hr = "" if row["hidden_rmse_m"] is None else f"  hidden RMSE {row['hidden_rmse_m']:.4f} m"
        print(f"{row['method']:14s} filled {fc} cm  measured {row['measured_cm']:.2f} cm{hr}  "
              f"({row['filled_px_per_pair']:.0f} filled px a pair compared, {time.time() - t0:.0f} s)",
              file=sys.stderr, flush=True)
    raw_ok = [x for x in raw_rows if x is not None]
    raw_cm = 100 * float(np.mean(raw_ok)) if raw_ok else None
    refined_cm = None
    if any(m.endswith("+refine") for m in methods):  # the floor with the poses' motion refined by odometry
        from rgbd_repair.reconstruction.odometry import rgbd_odometry

        ref_rows = []
        for a, b in pairs:
            T = rgbd_odometry(b.rgb, b.depth, a.rgb, a.depth, b.intrinsics, 10.0, init=np.linalg.inv(a.pose) @ b.pose)
            pb = a.pose @ (np.linalg.inv(a.pose) @ b.pose if T is None else T)
            warped = reproject_depth(a.depth, a.intrinsics, a.pose, b.intrinsics, pb, b.depth.shape)
            ref_rows.append(_median_abs(warped, b.depth, (warped > 0) & (b.depth > 0)))
        refined_cm = 100 * float(np.mean([x for x in ref_rows if x is not None]))

    holes = float(np.mean([(inputs[b.index] <= 0).mean() for _, b in pairs]))
    print(f"\n{args.source}: {len(pairs)} consecutive pairs of shared frames ({pairs[0][0].name} .. {pairs[-1][1].name}), "
          f"{holes * 100:.1f} % of frame t's pixels missing on average; |frame t's output - frame t-1's output "
          "re-projected into t|, the median over a pair's pixels, the mean over pairs")
    prot = args.holes == "protocol"
    print(f"({'the SPEC protocol holes hidden as well' if prot else 'each frame with its own holes'})")
    print("| method | filled pixels of t (cm) | measured pixels of t: the floor (cm) |" + (" hidden-pixel RMSE (m) |" if prot else ""))
    print("|---|---|---|" + ("---|" if prot else ""))
    print(f"| measured (raw): the raw frames | - | {raw_cm:.2f} |" + (" - |" if prot else ""))
    if refined_cm is not None:
        print(f"| measured (raw), the poses' motion refined by odometry | - | {refined_cm:.2f} |" + (" - |" if prot else ""))
    for row in table:
        fc = "-" if row["filled_cm"] is None else f"{row['filled_cm']:.2f}"
        hr = "-" if row["hidden_rmse_m"] is None else f"{row['hidden_rmse_m']:.4f}"
        print(f"| {row['method']} | {fc} | {row['measured_cm']:.2f} |" + (f" {hr} |" if prot else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"source": args.source, "holes": args.holes, "pairs": [[a.name, b.name] for a, b in pairs], "missing_fraction": holes,
             "raw_measured_cm": raw_cm, "raw_measured_m": raw_rows, "raw_refined_cm": refined_cm, "table": table, "per_pair": per_pair},
            indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
