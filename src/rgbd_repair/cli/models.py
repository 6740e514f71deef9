"""``demo``, ``export``, ``formats``: the built-in frame, ONNX graphs, the formats and cameras."""
from __future__ import annotations

import time
from pathlib import Path

from ..core.errors import RgbdError
from .common import grid_opt, model_opts, repair_options

EPILOG = {
    "demo": """examples:
  rgbd-repair demo                 # writes into ./rgbd-repair-demo
  rgbd-repair demo --out /tmp/demo""",
    "export": """examples:
  rgbd-repair export --model completion --out completion.onnx
  rgbd-repair export --model cascade --out cascade.onnx                 # complete + refine
  rgbd-repair export --model sr --scale 4 --out sr_x4.onnx
  rgbd-repair export --model cascade --scale 4 --weights paper --out cascade_x4.onnx   # with x4 inside the graph""",
    "formats": """examples:
  rgbd-repair formats"""
}


def add_parsers(add) -> None:
    sp = add("demo", "run the whole cascade on a built-in rendered frame and write the results", EPILOG["demo"])
    sp.add_argument("--out", default="rgbd-repair-demo", help="output folder (default: ./rgbd-repair-demo)")
    model_opts(sp)
    sp.set_defaults(func=cmd_demo)

    sp = add("export", "export a network (or the whole cascade) to ONNX with dynamic height and width", EPILOG["export"])
    sp.add_argument("--model", required=True, choices=["completion", "refiner", "sr", "cascade"])
    sp.add_argument("--out", required=True)
    sp.add_argument("--scale", type=int, default=None, choices=[1, 2, 4, 8],
                    help="super-resolution scale: --model sr (default 4) or inside the cascade (default 1: none; "
                         "weight sets whose super-resolution is GuidedSR, default and realtime, export it apart)")
    grid_opt(sp)  # --model sr: which pixel grid's network (weights with one network per grid)
    model_opts(sp)
    sp.set_defaults(func=cmd_export)

    sp = add("formats", "list the depth formats and camera presets", EPILOG["formats"])
    sp.set_defaults(func=cmd_formats)


def cmd_demo(args) -> int:
    import numpy as np

    from ..core.files import write_all
    from ..core.geometry import to_point_cloud
    from ..data.synthetic import demo_frame
    from ..evaluation.metrics import depth_errors
    from ..io.depth import write_depth
    from ..io.images import write_rgb
    from ..io.ply import write_ply
    from ..pipeline.frames import write_mask
    from ..pipeline.options import build_repairer
    from ..viz.preview import depth_panel

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame = demo_frame()
    rep = build_repairer(repair_options(args))
    t = time.perf_counter()
    rep.repair(frame.rgb, frame.depth_raw)  # the first call pays one-time costs (allocator, kernels, graphs)
    first_ms = 1e3 * (time.perf_counter() - t)
    warm = []
    for _ in range(3):  # warm: what every later frame costs, the median of three (one call can catch a busy moment)
        t = time.perf_counter()
        res = rep.repair(frame.rgb, frame.depth_raw)
        warm.append(1e3 * (time.perf_counter() - t))
    hidden = frame.depth_raw == 0
    err = depth_errors(res.depth, frame.depth_true, hidden)
    files = {
        "colour": out / "rgb.png", "raw depth (uint16 mm)": out / "depth_raw.png",
        "repaired depth (uint16 mm)": out / "depth_repaired.png", "filled pixels": out / "filled_mask.png",
        "preview": out / "preview.png", "point cloud": out / "cloud_repaired.ply",
    }
    writes = [
        (files["colour"], lambda p: write_rgb(p, frame.rgb)),
        (files["raw depth (uint16 mm)"], lambda p: write_depth(p, frame.depth_raw, "uint16_mm")),
        (files["repaired depth (uint16 mm)"], lambda p: write_depth(p, res.depth, "uint16_mm")),
        (files["filled pixels"], lambda p: write_mask(p, res.filled)),
        (files["preview"], lambda p: write_rgb(p, depth_panel(frame.rgb, frame.depth_raw, res.depth, res.filled))),
        (files["point cloud"], lambda p: write_ply(p, *to_point_cloud(res.depth, frame.rgb, frame.intrinsics))),
    ]
    line = ""
    if 4 in rep.scales:
        lr = frame.depth_raw[::4, ::4]
        sr = rep.upsample(frame.rgb, lr, 4, grid="corner")
        files["x4 super-resolution preview"] = out / "preview_x4.png"
        writes.append((files["x4 super-resolution preview"],
                       lambda p: write_rgb(p, depth_panel(frame.rgb, lr, sr.depth, None, "input 160x120", "x4 output"))))
        e4 = depth_errors(sr.depth, frame.depth_true)
        line = f"; x4 from 160x120: RMSE {e4['rmse'] * 100:.1f} cm over all pixels"
    write_all(writes)
    print(f"rgbd-repair demo ({rep.name}): a rendered 640x480 room, {int(hidden.sum())} of {hidden.size} depth pixels missing")
    print(f"filled every hole in {float(np.median(warm)):.0f} ms a frame (the median of 3 warm calls; the first "
          f"took {first_ms:.0f} ms); hidden-pixel RMSE {err['rmse'] * 100:.1f} cm against the rendered truth{line}")
    for k, p in files.items():
        print(f"  {k:30s} {p}")
    return 0


def cmd_export(args) -> int:
    from ..core.files import check_writable
    from ..nn.export import Cascade, export_onnx
    from ..nn.super_resolution import GuidedSR
    from ..nn.weights import sr_key
    from ..pipeline.options import build_repairer

    if args.scale is None:
        args.scale = 4 if args.model == "sr" else 1

    out = Path(args.out)
    if out.suffix.lower() != ".onnx":
        raise RgbdError(f"{out}: the output should end in .onnx")
    check_writable(out)

    rep = build_repairer(repair_options(args))  # the refiner's settings belong to the weight set too
    if args.model == "refiner":
        model, kind = rep.modules["refiner"], "refiner"
    else:
        if args.model == "completion":
            model = rep.modules["completion"]
            kind = getattr(model, "graph_kind", "completion")
        elif args.model == "sr":
            key = rep.sr_module_key(args.scale, args.lr_grid)  # the network that serves --lr-grid input
            model = rep.module(key)  # a clear error if that scale is not shipped
            kind = "sr_guided" if isinstance(model, GuidedSR) else "sr"
        else:
            sr = rep.modules.get(sr_key(args.scale)) if args.scale and args.scale > 1 else None
            if args.scale and args.scale > 1 and sr is None:
                rep.module(sr_key(args.scale))
            if isinstance(sr, GuidedSR):
                raise RgbdError(f"weights {args.weights} super-resolve with GuidedSR, whose inputs are built on the "
                                "pixel grid outside the graph; export the cascade with --scale 1 and the "
                                "super-resolution network with --model sr")
            model, kind = Cascade(rep.modules["completion"], rep.modules["refiner"], sr), "cascade"
        if model is None:
            raise RgbdError(f"weights {args.weights} have no completion network")
    export_onnx(kind, model, out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, dynamic height and width)")
    return 0


def cmd_formats(args) -> int:
    from ..core.cameras import CAMERAS, FORMAT_NAMES

    print("depth formats (--depth-format):")
    for n in FORMAT_NAMES:
        print(f"  {n}")
    print("cameras (--camera NAME sets the depth format and, where listed, the intrinsics):")
    for c in CAMERAS.values():
        intr = "fx {:g} fy {:g} cx {:g} cy {:g} at {}x{}".format(*c.intrinsics) if c.intrinsics else "no nominal intrinsics"
        print(f"  {c.name:15s} {c.depth_format:25s} {intr:45s} {c.note}")
    return 0

