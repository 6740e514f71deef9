"""``evaluate`` and ``bench``: the protocols against the classical fills, the speed against the machine's floor."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..core.errors import RgbdError

EPILOG = {
    "evaluate": """examples:
  rgbd-repair evaluate --task completion --data ../shared/data --out eval/completion              # every test source
  rgbd-repair evaluate --task completion --data ../shared/data --source tum_fr1_xyz --limit 10 --out eval/c
  rgbd-repair evaluate --task sr --data ../shared/data --scale 4 --out eval/sr                     # our protocol
  rgbd-repair evaluate --task sr --data ../shared/data --scale 4 --protocol literature --out eval/sr_lit
  rgbd-repair evaluate --task sr --data ../shared/data --weights none --methods bicubic,joint_bilateral --out eval/b

completion methods: ours_complete, ours_complete_refine (need --weights), nearest, push_pull, opencv_telea,
  opencv_ns, ip_basic, colorization, propagation, realsense_left, realsense_farthest, realsense_nearest
super-resolution methods: ours (needs --weights), nearest, bilinear, bicubic, joint_bilateral, guided_filter
sources: every source of the split in index.csv that fits the task (super-resolution: the dense ones)
  unless --source is given""",
    "bench": """examples:
  rgbd-repair bench                                   # default weights, 640x480
  rgbd-repair bench --weights realtime --backend onnxruntime
  rgbd-repair bench --worst-case --json               # noise, random colour, 90% holes, one valid pixel"""
}



def add_parsers(add) -> None:
    sp = add("evaluate", "score ours and the classical baselines on the shared frames (same frames, same holes)",
             EPILOG["evaluate"])
    sp.add_argument("--task", required=True, choices=["completion", "sr"])
    sp.add_argument("--data", required=True, help="folder with index.csv (e.g. ../shared/data)")
    sp.add_argument("--split", default="test")
    sp.add_argument("--source", action="append", help="restrict to a source (repeatable; default: every source that fits)")
    sp.add_argument("--scale", type=int, default=4, choices=[2, 4, 8])
    sp.add_argument("--protocol", default="ours", choices=["ours", "literature", "unseen"],
                    help="super-resolution: ours (every s-th pixel, --downsample) or the literature's (bicubic "
                         "resize on the center grid, RMSE per frame, Middlebury on its disparity scale); "
                         "completion: ours (the SPEC's holes) or unseen (the yardstick outside the training "
                         "distribution: hole geometries of --variants, border band and depth edges apart, "
                         "--fold-weights; --weights may list several sets, comma-separated)")
    sp.add_argument("--fold-weights", action="append", metavar="FOLD=FILE",
                    help="protocol unseen: a completion network trained with FOLD held out "
                         "(structured_light or tof_stereo), scoring that fold's sources (repeatable)")
    sp.add_argument("--variants", nargs="+", choices=["protocol", "shift8", "border", "bands", "large"],
                    help="protocol unseen: the hole geometries (default: all five)")
    sp.add_argument("--downsample", default="nearest", choices=["nearest", "bilinear", "bicubic"],
                    help="super-resolution, protocol ours: how the low resolution is made (default nearest)")
    sp.add_argument("--limit", type=int, help="at most this many frames per source (spread over the sequence)")
    sp.add_argument("--methods", help="comma-separated subset of methods (listed below)")
    sp.add_argument("--weights", default="default", help="our weights (name or path); 'none' to run baselines only")
    sp.add_argument("--backend", default="torch", choices=["torch", "onnxruntime"])
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument("--quiet", action="store_true")
    sp.set_defaults(func=cmd_evaluate)

    sp = add("bench", "time each module against the machine's measured arithmetic floor", EPILOG["bench"])
    sp.add_argument("--size", default="640x480", help="output frame size WxH (default 640x480)")
    sp.add_argument("--weights", "--profile", dest="weights", default="default",
                    help="weight set name or path (default: default)")
    sp.add_argument("--backend", default="torch", choices=["torch", "onnxruntime"])
    sp.add_argument("--runs", type=int, default=15)
    sp.add_argument("--worst-case", action="store_true",
                    help="also time noisy depth, random colour, 90%% holes and a single valid pixel")
    sp.add_argument("--json", action="store_true", help="print JSON instead of the table")
    sp.set_defaults(func=cmd_bench)


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``rgbd-repair evaluate``."""
    from ..evaluation.protocols import evaluate_completion, evaluate_sr, task_sources
    from ..evaluation.unseen import evaluate_unseen
    from ..io.index import read_index

    weights = None if args.weights == "none" else args.weights
    methods = args.methods.split(",") if args.methods else None
    sources = tuple(args.source) if args.source else task_sources(args.data, args.split, args.task)
    if not sources:
        raise RgbdError(f"{args.data}: no source of split {args.split!r} fits task {args.task}")
    known = {f.source for f in read_index(args.data, split=args.split)}
    unknown = [s for s in sources if s not in known]
    if unknown:
        raise RgbdError(f"unknown source {unknown[0]!r} in split {args.split!r}; known: {', '.join(sorted(known))}")
    if args.task == "completion" and args.protocol == "unseen":
        folds = dict(kv.split("=", 1) for kv in (args.fold_weights or []))
        evaluate_unseen(args.data, args.out, [w for w in (weights or "").split(",") if w], folds or None,
                        tuple(args.source) if args.source else None, args.variants, args.limit, methods,
                        args.backend, args.seed, not args.quiet)
    elif args.protocol == "unseen":
        raise RgbdError("--protocol unseen is for --task completion")
    elif args.task == "completion":
        evaluate_completion(args.data, args.split, sources, args.limit, args.out,
                            weights, args.backend, methods, args.seed, not args.quiet)
    else:
        evaluate_sr(args.data, args.split, sources, args.scale, args.downsample, args.limit,
                    args.out, weights, args.backend, methods, not args.quiet, args.protocol)
    print((Path(args.out) / "results.md").read_text())
    extra = "" if args.protocol == "unseen" else ", error_histogram.png and panels"
    print(f"wrote {args.out}/results.json, results.md, per_frame.csv{extra}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """``rgbd-repair bench``: the table (or JSON) of :func:`rgbd_repair.evaluation.bench.run_bench`."""
    import numpy as np

    from ..evaluation.bench import format_table, run_bench

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise RgbdError(f"--size {args.size!r}: give WxH, e.g. 640x480") from None
    res = run_bench(args.weights, (w, h), args.backend, args.runs, args.worst_case)
    if args.json:  # strict JSON: a missing FLOP floor is null, not NaN
        for key in ("rows", "worst_case"):
            res[key] = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                        for r in res[key]]
        print(json.dumps(res, indent=1, allow_nan=False))
    else:
        print(format_table(res))
    return 0
