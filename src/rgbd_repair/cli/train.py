"""``train`` and ``adapt``: training on the shared frames, fine-tuning on a camera's own frames."""
from __future__ import annotations

import json
from pathlib import Path

from ..core.errors import RgbdError
from .common import camera_opts, depth_format, input_opts, open_input

EPILOG = {
    "train": """examples:
  rgbd-repair train completion --data ../shared/data --out runs/completion --config configs/paper/completion_default.json
  rgbd-repair train sr --data ../shared/data --out runs/sr_x4 --config configs/paper/sr_x4_default.json
  rgbd-repair train sr --data ../shared/data --out runs/sr_x4 --resume     # a stopped run, on from its checkpoint
  torchrun --nproc_per_node 2 -m rgbd_repair.cli train completion --data ../shared/data --out runs/ddp"""
}


def add_parsers(add) -> None:
    sp = add("train", "train the completion or super-resolution network on the shared frames", EPILOG["train"])
    sp.add_argument("task", choices=["completion", "sr", "error", "mix"],
                    help="completion, sr, error (the error head of a completion network: config key completion) "
                         "or mix (the fill mixer of completion networks: config key networks)")
    sp.add_argument("--data", required=True, help="folder with index.csv (e.g. ../shared/data)")
    sp.add_argument("--out", required=True, help="run folder (config, checkpoint, log, best weights)")
    sp.add_argument("--config", help="JSON training config (see configs/)")
    sp.add_argument("--steps", type=int, help="override the number of steps")
    sp.add_argument("--resume", action="store_true", help="continue the run in --out exactly (with its own config.json unless --config)")
    sp.add_argument("--quiet", action="store_true")
    sp.set_defaults(func=cmd_train)

    sp = add("adapt", "fine-tune the completion network on your camera's own frames (no ground truth needed)",
             EPILOG.get("adapt"))
    sp.add_argument("--rgb-dir", help="colour images of the camera, paired with depth by file stem")
    sp.add_argument("--depth-dir", help="depth images as the camera took them, holes and all")
    sp.add_argument("--associations", help="a TUM-style association file (ts rgb ts depth) instead of the folders")
    input_opts(sp)
    sp.add_argument("--every", type=int, default=10, help="a recording: use every N-th frame (default 10)")
    camera_opts(sp)
    sp.add_argument("--weights", default="default", help="the weight set (or .safetensors file or folder) to start from "
                                                         "(default: default)")
    sp.add_argument("--out", required=True, help="the adapted weight folder to write (then --weights FOLDER)")
    sp.add_argument("--steps", type=int, default=400, help="fine-tuning steps (default 400: 4-5 min of default on 2 cores)")
    sp.add_argument("--limit", type=int, default=64, help="use at most this many frames (default 64): spread over a "
                                                          "folder, the first of a recording")
    sp.add_argument("--threads", type=int, default=0, help="CPU threads (default: PyTorch's)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=cmd_adapt)


def cmd_train(args) -> int:
    from ..training.config import load_config
    from ..training.loop import train

    config = args.config
    if config is None and args.resume and (Path(args.out) / "config.json").is_file():
        config = Path(args.out) / "config.json"  # the run's own
    cfg = load_config(config, task=args.task, data=args.data, out=args.out, steps=args.steps)
    metrics = train(cfg, resume=args.resume, progress=not args.quiet)
    print(json.dumps({"run": cfg.out, "validation": metrics}))
    return 0


def cmd_adapt(args) -> int:
    """Fine-tune a weight set's completion network on a folder of the user's own frames."""
    import numpy as np

    from ..io.index import Frame
    from ..pipeline.folder import folder_pairs
    from ..training.adapt import adapt

    if args.input:  # a recording: every --every-th frame, the first --limit of them
        from ..data.sources import MemoryFrame

        rec = open_input(args)
        frames = []
        for i, fr in enumerate(rec.frames()):
            if i % max(args.every, 1) == 0:
                frames.append(MemoryFrame("adapt", fr.name or f"{fr.index:06d}", fr.rgb, fr.depth))
                if len(frames) >= args.limit:
                    break
    elif args.associations or (args.rgb_dir and args.depth_dir):  # a folder: --limit frames spread over it
        fmt = depth_format(args)
        nan = float("nan")
        frames = [Frame(source="adapt", split="train", frame=stem, rgb_path=rgb, depth_path=depth, depth_format=fmt,
                        fx=nan, fy=nan, cx=nan, cy=nan, registered=True, holes=True)
                  for stem, rgb, depth in folder_pairs(args.rgb_dir, args.depth_dir, args.associations)[0]]
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, min(args.limit, len(frames))).round().astype(int)]
    else:
        raise RgbdError("give the camera's frames as --rgb-dir and --depth-dir (paired by file stem), --associations "
                        "or --input RECORDING")
    summary = adapt(args.weights, frames, args.out, steps=args.steps, threads=args.threads, progress=not args.quiet)
    r = summary["held_out_ratio_to_telea"]
    steps = f"{summary['steps']} step{'s' if summary['steps'] != 1 else ''}"
    print(f"adapted {summary['adapted_from']} on {summary['frames']} frames ({steps}); on the "
          f"{summary['held_out']} frames held out, hidden-pixel RMSE {r['before']:.3f}x -> {r['after']:.3f}x OpenCV "
          f"Telea's (step {summary['best_step']}); use it with --weights {args.out}")
    if summary["best_step"] == 0:
        print("no step did better than the network it started from on the held-out frames: the folder holds that "
              "network unchanged (more frames or --steps may help)")
    mix = summary.get("mixer")
    if mix:
        m = mix["held_out_ratio_to_telea"]
        print(f"its fill mixer fine-tuned too ({mix['steps']} steps): the mix {m['before']:.3f}x -> {m['after']:.3f}x "
              f"Telea's on the held-out frames (step {mix['best_step']}; the adapted network alone {m['network']:.3f}x)")
    judge = "fill mixer" if mix else "error head"
    cal = summary.get("error_head")
    if cal and cal.get("kept_starting"):
        print(f"its {judge} keeps the bound calibration of {summary['adapted_from']} ({cal['kept_starting']}); "
              "pass --camera at repair time for that camera kind's bound")
    elif cal and len(cal["knots"][0]) > 1:
        a = cal["5cm_after"]
        print(f"its {judge}'s bound calibrated on the held-out frames ({cal['pixels']} hidden pixels): --max-error "
              f"0.05 keeps {a['kept']:.0%} of their fills, {a['within']:.0%} of those within 5 cm")
    elif cal:
        print(f"its {judge}'s bound could not be calibrated on the held-out frames (too few of their fills within "
              "any bound); --max-error reads its own bound")
    return 0

