"""``pointcloud``: a frame back-projected to a coloured PLY point cloud (and a Poisson mesh)."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..core.errors import RgbdError
from .common import depth_format, grid_opt

EPILOG = {
    "pointcloud": """examples:
  rgbd-repair pointcloud --rgb color.png --depth repaired.png --camera kinect_v1 --out cloud.ply
  rgbd-repair pointcloud --rgb c.png --depth d.png --intrinsics cam.json --out cloud.ply --mesh mesh.ply
  rgbd-repair pointcloud --rgb c.png --depth d.png --fx 525 --fy 525 --cx 319.5 --cy 239.5 --out cloud.ply"""
}


def add_parsers(add) -> None:
    sp = add("pointcloud", "back-project a frame to a coloured binary PLY point cloud (and a Poisson mesh)",
             EPILOG["pointcloud"])
    sp.add_argument("--rgb", required=True, help="colour image registered to the depth (same size)")
    sp.add_argument("--depth", required=True, help="depth image (e.g. the output of repair)")
    sp.add_argument("--camera", "--preset", dest="camera",
                    help="camera preset: depth format and nominal intrinsics (see 'rgbd-repair formats')")
    sp.add_argument("--depth-format", help="depth format (default: the --camera's, else uint16_mm)")
    sp.add_argument("--intrinsics", help="JSON: Open3D's (width, height, intrinsic_matrix) or fx, fy, cx, cy")
    for k in ("fx", "fy", "cx", "cy"):
        sp.add_argument(f"--{k}", type=float, help=f"intrinsics {k} in pixels (all four together)")
    sp.add_argument("--scale", type=float, default=None, help="the depth is this many times the intrinsics' resolution (after super-resolution)")
    grid_opt(sp)
    sp.add_argument("--weights", default=None, help=argparse.SUPPRESS)
    sp.add_argument("--out", required=True, help="output .ply")
    sp.add_argument("--mesh", help="also write a Poisson surface mesh (.ply); needs the 'mesh' extra (Open3D)")
    sp.set_defaults(func=cmd_pointcloud)


def cmd_pointcloud(args) -> int:
    from ..core.cameras import get_camera
    from ..core.geometry import (
        INTRINSICS_PRESETS,
        Intrinsics,
        load_intrinsics,
        to_point_cloud,
    )
    from ..io.depth import read_depth
    from ..io.images import check_pair, read_rgb
    from ..io.ply import write_ply
    from ..pipeline.frames import refuse_overwrite
    from ..reconstruction.mesh import poisson_mesh

    if args.weights is not None:
        raise RgbdError("pointcloud runs no network, so --weights does not apply; repair the frame first "
                        "(rgbd-repair repair --weights NAME ...), then back-project the result")
    from ..core.files import check_writable

    out = check_writable(args.out, (".ply",), "point cloud (PLY)")
    if args.mesh:
        check_writable(args.mesh, (".ply",), "mesh (PLY)")
    refuse_overwrite([out] + ([Path(args.mesh)] if args.mesh else []), [Path(args.rgb), Path(args.depth)])
    cam = get_camera(args.camera) if args.camera else None
    depth = read_depth(args.depth, depth_format(args))
    rgb = read_rgb(args.rgb)
    if args.intrinsics:
        intr = load_intrinsics(args.intrinsics)
    elif None not in (args.fx, args.fy, args.cx, args.cy):
        intr = Intrinsics(args.fx, args.fy, args.cx, args.cy)
    elif cam is not None:
        if cam.name not in INTRINSICS_PRESETS:
            raise RgbdError(f"camera {cam.name} has no nominal intrinsics ({cam.note}); give --intrinsics cam.json "
                            "or --fx --fy --cx --cy")
        intr = INTRINSICS_PRESETS[cam.name]
    else:
        raise RgbdError("give the camera: --camera NAME, --intrinsics cam.json, or all of --fx --fy --cx --cy")
    if args.scale and args.scale != 1:
        intr = intr.scaled(args.scale, args.lr_grid)
    elif intr.width and intr.width != depth.shape[1]:
        s = depth.shape[1] / intr.width
        if abs(s * intr.height - depth.shape[0]) > 0.5 or s not in (0.5, 2.0, 4.0, 8.0, 0.25):
            raise RgbdError(f"{args.depth}: is {depth.shape[1]}x{depth.shape[0]} but the intrinsics are for "
                            f"{intr.width}x{intr.height}; pass --scale for an up-sampled frame")
        intr = intr.scaled(s, args.lr_grid)
    if rgb.shape[:2] != depth.shape:
        check_pair(rgb, depth, args.rgb, args.depth)
    pts, cols = to_point_cloud(depth, rgb, intr)
    if args.mesh:
        from ..core import extras

        extras.open3d()  # say how to install Open3D before writing anything
    write_ply(out, pts, cols)
    msg = f"wrote {out} ({len(pts)} points, fx={intr.fx:g} fy={intr.fy:g} cx={intr.cx:g} cy={intr.cy:g})"
    if args.mesh:
        n = poisson_mesh(pts, cols, args.mesh)
        msg += f" and {args.mesh} ({n} triangles)"
    print(msg)
    return 0

