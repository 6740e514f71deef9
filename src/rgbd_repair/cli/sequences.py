"""``repair --input RECORDING`` and ``fuse``: sequences read with rgbd_repair.io.recordings."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from ..core.errors import RgbdError
from .common import camera_opts, model_opts, open_input, recording_opts, repair_options

# fuse's fill bound where the weights have an error head: on 7-Scenes (a train source) as complete as
# every fill (0.942) and more accurate (median 0.09 against 0.10 cm; docs/RECORDINGS.md)
FUSE_MAX_ERROR = 0.2

FUSE_EPILOG = """examples:
  rgbd-repair fuse --input rgbd_dataset_freiburg1_xyz --out mesh.ply
  rgbd-repair fuse --input walk.db3 --out mesh.ply --max-error 0.05 --rerun fuse.rrd
  rgbd-repair fuse --input rgbd_dataset_freiburg1_xyz --out raw.ply --no-repair"""


def add_parsers(add) -> None:
    sp = add("fuse", "integrate a sequence into a TSDF volume (Open3D) and write the mesh and a point cloud", FUSE_EPILOG)
    recording_opts(sp, fuse=True)
    sp.add_argument("--out", required=True, help="output mesh (.ply); the point cloud goes beside it (*_cloud.ply)")
    camera_opts(sp)
    sp.add_argument("--repair", action=argparse.BooleanOptionalAction, default=True,
                    help="repair each frame before fusing it (default) or fuse the raw depth")
    sp.add_argument("--voxel", type=float, default=0.01, help="TSDF voxel size in metres (default 0.01)")
    sp.add_argument("--max-depth", type=float, default=4.0, help="ignore depth beyond this many metres (default 4)")
    sp.add_argument("--odometry", action="store_true",
                    help="track the camera with Open3D's RGB-D odometry even where the input has poses")
    sp.add_argument("--max-error", type=float, metavar="METRES",
                    help=f"fuse only the fills whose 90%% error bound is at most this (default {FUSE_MAX_ERROR:g} "
                         "where the weights have an error head or a fill mixer; 0.05: a map as accurate as the raw frames, less "
                         "complete); needs weights with an error head or a fill mixer")
    sp.add_argument("--all-fills", action="store_true",
                    help="fuse every fill, whatever its error bound (no default --max-error)")
    sp.add_argument("--fills", choices=("apart", "together"), default="apart",
                    help="apart (default): the measured depth in a volume of its own, the fills' surface added only "
                         "where it is neither on the measured surface nor in space a camera saw through, so a fill "
                         "never erases what was measured; together: one volume for all (fills averaged in)")
    sp.add_argument("--drop-outliers", action="store_true",
                    help="treat isolated readings far from every neighbour (sensor specks) as holes before filling")
    sp.add_argument("--limit", type=int, help="fuse at most this many frames")
    sp.add_argument("--quiet", action="store_true")
    model_opts(sp)
    sp.set_defaults(func=cmd_fuse)


def repair_recording_command(args: argparse.Namespace) -> int:
    """``rgbd-repair repair --input RECORDING --out OUTPUT`` (the command line's recording mode)."""
    from ..io.recordings import camera_kind_of
    from ..pipeline.options import build_repairer
    from ..pipeline.sequence import repair_recording

    for opt in ("rgb", "depth", "rgb_dir", "depth_dir", "out_dir", "associations"):
        if getattr(args, opt, None):
            raise RgbdError(f"--input reads the colour and depth from the recording; drop --{opt.replace('_', '-')}")
    if not args.out:
        raise RgbdError("give --out: a bag of the input's kind (ROS 1 *.bag; ROS 2 folder, *.db3 or *.mcap; "
                        "RealSense *.db3) or a folder ending in / for 16-bit PNGs")
    rec = open_input(args)
    rep = build_repairer(repair_options(args), camera_kind=camera_kind_of(rec))
    t0 = time.time()
    info = repair_recording(rec, args.out, rep, scale=args.scale or 1, grid=args.lr_grid,
                            keep_measured=args.keep_measured, rerun=args.rerun, progress=not args.quiet,
                            temporal=args.temporal, refine_poses=args.refine_poses)
    dt = time.time() - t0
    extra = f", {info['skipped']} depth frames without a colour frame skipped" if info["skipped"] else ""
    if info["temporal"]:
        t = info["temporal"]
        extra += (f", temporal: {100 * t['smoothed_px'] / max(t['filled_px'], 1):.0f} % of the fills smoothed with the "
                  f"history" + (f", {t['restarts']} restarts" if t["restarts"] else "")
                  + (f", the odometry kept the given motion at {t['refine_failed']} frames"
                     if t["refine_failed"] else ""))
    via = f" via {info['backend']}" if info.get("backend") else ""
    print(f"wrote {info['frames']} repaired frames of {rec.kind}{via} {args.input} to {args.out} "
          f"({info['frames'] / max(dt, 1e-9):.2f} frames/s{extra})" + (f"; Rerun log {args.rerun}" if args.rerun else ""))
    return 0


def cmd_fuse(args: argparse.Namespace) -> int:
    """``rgbd-repair fuse --input RECORDING-or-FOLDER --out MESH.ply``."""
    from ..core import extras
    from ..core.files import check_writable
    from ..io.recordings import camera_kind_of
    from ..pipeline.options import build_repairer
    from ..pipeline.sequence import fuse_recording

    extras.open3d()  # say how to install Open3D before reading anything
    check_writable(args.out, (".ply",), "mesh (PLY)")
    check_writable(Path(args.out).with_name(f"{Path(args.out).stem}_cloud.ply"))
    if args.rerun:
        check_writable(args.rerun)
    if (args.temporal or args.max_error) and not args.repair:
        raise RgbdError("--temporal and --max-error act on the repaired fills; drop --no-repair")
    rec = open_input(args)
    if args.all_fills and args.max_error is not None:
        raise RgbdError("--all-fills fuses every fill and --max-error only some: give one")
    opts = replace(repair_options(args), default_max_error=None if args.all_fills else FUSE_MAX_ERROR)
    rep = build_repairer(opts, camera_kind=camera_kind_of(rec)) if args.repair else None
    t0 = time.time()
    res, mesh, cloud = fuse_recording(rec, args.out, rep, temporal=args.temporal, refine_poses=args.refine_poses,
                                      voxel=args.voxel, max_depth=args.max_depth, odometry=args.odometry,
                                      limit=args.limit, rerun=args.rerun, progress=not args.quiet,
                                      fills=args.fills)
    poses = "Open3D RGB-D odometry" + (f", {res.lost} frames not registered" if res.lost else "") if res.odometry \
        else "the recording's poses"
    how = ("raw" if rep is None else "repaired" + (" with their history" if args.temporal is not False else "")
           + f", fills {res.fills}" + (f" within a {rep.max_error:g} m bound" if rep.max_error else ", every fill"))
    print(f"fused {res.frames} {how} frames of {rec.kind} {args.input} "
          f"({res.volume}, voxel {args.voxel * 100:g} cm, {poses}) in {time.time() - t0:.1f} s: wrote {mesh} "
          f"({len(res.mesh.triangles)} triangles) and {cloud} ({len(res.cloud.points)} points)"
          + (f"; Rerun log {args.rerun}" if args.rerun else ""))
    return 0
