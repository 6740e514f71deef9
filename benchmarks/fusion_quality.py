"""What repair does to a reconstruction: TUM fr1/xyz (or 7-Scenes) frames with their poses, regions
hidden with the evaluation hole protocol (rgbd_repair.data.holes.evaluation_holes, seeded per frame),
fused into a TSDF volume (rgbd_repair.reconstruction.fusion) as (a) the hidden-hole frames raw, (b) Telea-filled,
(c) repaired with `default` and `realtime`, `default --temporal` (the frames in order, fills
smoothed with the re-projected history) and `default --max-error` (fills whose 90 % error bound is
above it left empty), against (d) the unhidden frames as the reference.

Completeness: the fraction of the reference mesh's vertices within 2 cm of the fused mesh's
triangles; accuracy: the reverse distance (the fused vertices to the reference's triangles: mean,
median, and the fraction within 2 cm). Usage:

    python benchmarks/fusion_quality.py --data ../shared/data --frames 24 --voxel 0.01
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--sequence", default="tum_fr1_xyz", choices=("tum_fr1_xyz", "7scenes_redkitchen"),
                    help="the shared sequence with poses (default tum_fr1_xyz)")
    ap.add_argument("--frames", type=int, default=24, help="the first N shared frames (default 24)")
    ap.add_argument("--voxel", type=float, default=0.01)
    ap.add_argument("--max-depth", type=float, default=3.0)
    ap.add_argument("--within", type=float, default=0.02)
    ap.add_argument("--max-error", type=float, default=0.05,
                    help="the bound of the 'default --max-error' row: fills whose 90 %% error bound is above it stay empty")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only-hidden", action="store_true",
                    help="keep each frame's own (real) holes empty after filling: score the hidden regions only")
    ap.add_argument("--json", help="also write the table as JSON here")
    ap.add_argument("--rows", nargs="*", help="only these rows (by name; the reference always)")
    args = ap.parse_args()

    from rgbd_repair.classical.fills import inpaint_telea
    from rgbd_repair.reconstruction.fusion import fuse_frames, surface_distances
    from rgbd_repair.data.holes import evaluation_holes
    from rgbd_repair.io.recordings.open import open_recording
    from rgbd_repair.pipeline.repairer import Repairer
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    root = Path(args.data) / args.sequence
    if not root.is_dir():
        print(f"skipped: {root} not found (give --data ../shared/data)", file=sys.stderr)
        return 0
    frames = [f for f in itertools.islice(open_recording(root), args.frames) if f.pose is not None]
    if not frames:
        print(f"skipped: {root} has no frames with poses", file=sys.stderr)
        return 0
    holed = []  # the frames with regions hidden: what every row but the reference fuses (its depth is the "measured")
    for f in frames:
        rng = np.random.default_rng(args.seed * 100003 + f.index)
        mask = evaluation_holes(f.depth <= 0, rng) & (f.depth > 0)
        holed.append(replace(f, depth=np.where(mask, 0.0, f.depth).astype(np.float32)))
    frac = float(np.mean([(f.depth > 0).mean() - (g.depth > 0).mean() for f, g in zip(frames, holed)]))
    reps = {name: Repairer.from_pretrained(name) for name in ("default", "realtime")}
    bounded = Repairer.from_pretrained("default", confidence=True, max_error=args.max_error)
    real_holes = {f.index: f.depth > 0 for f in frames}

    def keep(f, d):  # --only-hidden: the frame's real holes stay holes
        return np.where(real_holes[f.index], d, 0.0).astype(np.float32) if args.only_hidden else d

    def temporal(rep):
        seq = TemporalRepairer(rep)
        return lambda f: keep(f, seq.repair(f.rgb, f.depth, f.intrinsics, f.pose).depth)

    telea = lambda f: keep(f, inpaint_telea(f.rgb, f.depth))  # noqa: E731
    default = lambda f: keep(f, reps["default"].repair(f.rgb, f.depth).depth)  # noqa: E731
    # (name, frames, depth_fn, fills): "together" is one volume (fills averaged with the measurements),
    # "apart" the default (fills never carve the measured surface)
    methods = [
        ("reference (unhidden)", frames, None, "apart"),
        ("raw (hidden holes)", holed, None, "apart"),
        ("OpenCV Telea, together", holed, telea, "together"),
        ("OpenCV Telea", holed, telea, "apart"),
        ("default, together", holed, default, "together"),
        ("default", holed, default, "apart"),
        ("realtime", holed, lambda f: keep(f, reps["realtime"].repair(f.rgb, f.depth).depth), "apart"),
        ("default --temporal, together", holed, temporal(reps["default"]), "together"),
        ("default --temporal", holed, temporal(reps["default"]), "apart"),
        (f"default --temporal --max-error {args.max_error:g}", holed, temporal(bounded), "apart"),
    ]
    rows, ref_pts = [], None
    for name, seq_frames, fn, fills in methods:
        if args.rows and name not in args.rows and ref_pts is not None:
            continue
        t = time.time()
        res = fuse_frames(seq_frames, voxel=args.voxel, max_depth=args.max_depth, depth_fn=fn, odometry=False,
                          fills=fills)
        pts = np.asarray(res.mesh.vertices)
        if ref_pts is None:
            ref_pts = res.mesh
        s = surface_distances(ref_pts, res.mesh, args.within)
        rows.append({"method": name, **s, "vertices": len(pts), "seconds": round(time.time() - t, 1),
                     "volume": res.volume, "fill_points": res.fill_points, "fill_points_dropped": res.fill_points_dropped})
        print(f"{name:22s} completeness {s['completeness']:.4f}  accuracy mean {s['accuracy_mean_m'] * 100:.2f} cm "
              f"median {s['accuracy_median_m'] * 100:.2f} cm  within {args.within * 100:g} cm {s['precision']:.4f}  "
              f"({len(pts)} vertices, fill points {res.fill_points} kept {res.fill_points_dropped} dropped, "
              f"{time.time() - t:.0f} s)", flush=True)
    print(f"\n{len(frames)} frames of {args.sequence} with their poses, "
          f"{frac * 100:.1f} % of pixels hidden a frame on average, voxel {args.voxel * 100:g} cm, "
          f"depth < {args.max_depth:g} m, volume {rows[0]['volume']}\n")
    print("| input | completeness (ref. within 2 cm) | accuracy mean | accuracy median | fused within 2 cm |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['method']} | {r['completeness']:.3f} | {r['accuracy_mean_m'] * 100:.2f} cm | "
              f"{r['accuracy_median_m'] * 100:.2f} cm | {r['precision']:.3f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "hidden_fraction": frac, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
