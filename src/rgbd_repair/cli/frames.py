"""``repair``, ``complete``, ``refine``, ``upsample``: one frame, a folder (local or Ray) or a recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..core.errors import RgbdError
from .common import (
    EXIT_FAILED,
    camera_opts,
    depth_format,
    grid_opt,
    model_opts,
    recording_opts,
    repair_options,
    report_leftovers,
)

EPILOG = {
    "repair": """examples:
  rgbd-repair repair --rgb color.png --depth depth.png --out repaired.png
  rgbd-repair repair --rgb color.png --depth depth.png --camera tum --scale 4 --out big.png
  rgbd-repair repair --rgb color.png --depth depth.png --camera kinect_v2 --drop-outliers --out repaired.png
  rgbd-repair repair --rgb-dir rgb/ --depth-dir depth/ --out-dir repaired/ --weights realtime""",
    "complete": """examples:
  rgbd-repair complete --rgb color.png --depth depth.png --out filled.png --save-mask filled_mask.png
  rgbd-repair complete --rgb c.jpg --depth d.png --depth-format realsense_l515 --out f.png --save-preview p.png""",
    "refine": """examples:
  rgbd-repair refine --rgb color.png --depth depth.png --out refined.png
  rgbd-repair refine --rgb color.png --depth depth.png --weights realtime --out refined.png   # its 5x5 refiner""",
    "upsample": """examples:
  rgbd-repair upsample --rgb color_640x480.png --depth depth_160x120.png --scale 4 --out depth_640x480.png
  rgbd-repair upsample --rgb c.png --depth every4th.png --scale 4 --lr-grid corner --out d.png

--lr-grid center (default): low-resolution pixel i covers output pixels s*i .. s*i+s-1, as a real
low-resolution sensor registered to a colour camera or any image resize gives. --lr-grid corner:
pixel i is output pixel s*i (every s-th pixel), and measured pixels are kept there exactly.""",
}

HELP = {"repair": "complete, refine and optionally super-resolve (--scale) a frame",
        "complete": "fill the depth holes (measured pixels kept)",
        "refine": "colour-guided joint bilateral refinement of depth",
        "upsample": "guided depth super-resolution: colour at the target size, depth --scale times smaller"}


def add_parsers(add) -> None:
    for name, help_ in HELP.items():
        sp = add(name, help_, EPILOG[name])
        sp.add_argument("--rgb", help="colour image (PNG/JPEG; RGBA and grayscale accepted)")
        sp.add_argument("--depth", help="depth image")
        sp.add_argument("--out", help="output depth file")
        sp.add_argument("--rgb-dir", help="folder mode: colour images, paired with depth by file stem")
        sp.add_argument("--depth-dir", help="folder mode: depth images")
        sp.add_argument("--out-dir", help="folder mode: output folder")
        sp.add_argument("--associations", help="folder mode: TUM-style association file (ts rgb ts depth)")
        if name == "repair":
            recording_opts(sp)
        camera_opts(sp)
        sp.add_argument("--out-format", help="output depth format (default: the input's)")
        if name in ("repair", "upsample"):
            sp.add_argument("--scale", type=int, default=None if name == "upsample" else 1, choices=[1, 2, 4, 8],
                            help="super-resolution factor" + (" (required)" if name == "upsample" else " (default 1: none)"))
            grid_opt(sp)
        else:
            sp.set_defaults(scale=1, lr_grid="center")
        if name != "refine":
            sp.add_argument("--drop-outliers", action="store_true",
                            help="treat isolated readings far from every neighbour (sensor specks) as holes before "
                                 "filling (default: every measured pixel is kept)")
        sp.add_argument("--keep-measured", action=argparse.BooleanOptionalAction, default=True,
                        help="keep every measured pixel exactly (default) or return the raw network output")
        sp.add_argument("--save-mask", help="also write the filled pixels as a PNG mask (folder mode: any value turns it on)")
        sp.add_argument("--save-preview", help="also write a preview PNG (folder mode: any value turns it on)")
        if name in ("repair", "complete"):
            sp.add_argument("--save-confidence", metavar="FILE",
                            help="also write the expected absolute error of each fill: .png (16-bit mm), .npy or "
                                 ".pfm (float metres); 0 at measured pixels (folder mode: any value turns it on, "
                                 "<stem>_error.png; --input: any value, on <depth topic>_error in a bag, "
                                 "error/NAME.png in a folder, and in the --rerun log); needs weights with an error head "
                                 "or a fill mixer")
            sp.add_argument("--max-error", type=float, metavar="METRES",
                            help="leave a hole where a fill may be off by more than this: its 90%% error bound is above it (e.g. 0.05)")
        sp.add_argument("--quiet", action="store_true", help="no progress bar")
        sp.add_argument("--workers", type=int, default=1,
                        help="folder mode: frames processed in this many processes at once (default 1)")
        sp.add_argument("--engine", default="local", choices=["local", "ray"],
                        help="folder mode: local (default; --workers processes here) or ray (a pool of Ray actors, "
                             "--workers of them, default one per CPU; a manifest in --out-dir, reruns skip "
                             "verified frames; needs pip install rgbd-repair[ray])")
        sp.add_argument("--address", help="--engine ray: a running Ray cluster to join (ray start --head prints it; "
                                          "default: a local Ray with this machine's cores)")
        sp.add_argument("--connect-timeout", type=float, default=15.0, metavar="SECONDS",
                        help="--engine ray --address: how long the cluster may take to answer (default 15)")
        sp.add_argument("--num-gpus-per-worker", type=float, default=0.0,
                        help="--engine ray: GPUs per actor (e.g. 1 or 0.5; default 0: CPU)")
        model_opts(sp)  # refine: the weight set's refiner settings (realtime: 5x5 window)
        sp.set_defaults(func=cmd_frames)


def frame_job(args: argparse.Namespace, progress: bool = False):
    """The command's :class:`rgbd_repair.pipeline.FrameJob`."""
    from ..pipeline.frames import FrameJob

    return FrameJob(args.command, repair_options(args, progress=progress), depth_format=depth_format(args),
                    out_format=args.out_format, scale=args.scale, lr_grid=args.lr_grid,
                    keep_measured=args.keep_measured, save_mask=bool(args.save_mask),
                    save_preview=bool(args.save_preview), save_confidence=bool(getattr(args, "save_confidence", None)))


def cmd_frames(args: argparse.Namespace) -> int:
    """repair / complete / refine / upsample, on one frame, a folder or a recording."""
    if getattr(args, "input", None):  # a recording or a sequence folder (rgbd_repair.io.recordings)
        from .sequences import repair_recording_command

        return repair_recording_command(args)
    if getattr(args, "temporal", None):
        raise RgbdError("--temporal needs a sequence in order, with its camera: give it as --input (a recording or a "
                        "TUM / 7-Scenes folder)")
    if args.command in ("upsample",) and not args.scale:
        raise RgbdError("upsample needs --scale (2, 4 or 8)")
    if args.engine != "ray" and (args.address or args.num_gpus_per_worker):
        raise RgbdError("--address and --num-gpus-per-worker are options of the Ray engine; add --engine ray")
    if args.rgb_dir or args.depth_dir or args.associations:
        if not args.out_dir:
            raise RgbdError("folder mode needs --out-dir")
        return _folder(args)
    if args.engine == "ray":
        raise RgbdError("--engine ray runs folder mode; give --rgb-dir/--depth-dir/--out-dir or --associations")
    return _one_frame(args)


def _one_frame(args: argparse.Namespace) -> int:
    from ..pipeline.frames import repair_frame_files
    from ..pipeline.options import build_repairer

    for name in ("rgb", "depth", "out"):
        if not getattr(args, name):
            raise RgbdError(f"give --{name} (or --rgb-dir/--depth-dir/--out-dir for a folder)")
    for name in ("rgb", "depth"):
        p = Path(getattr(args, name))
        if not p.is_file():
            raise RgbdError(f"{p}: no such file; check --{name}")
    job = frame_job(args, progress=not args.quiet)
    check_frame_outputs(job, args)  # before the weights load and the frame is computed
    rep = build_repairer(job.repair)
    info = repair_frame_files(job, rep, Path(args.rgb), Path(args.depth), Path(args.out),
                              Path(args.save_mask) if args.save_mask else None,
                              Path(args.save_preview) if args.save_preview else None,
                              Path(args.save_confidence) if getattr(args, "save_confidence", None) else None)
    times = ", ".join(f"{k} {v:.0f} ms" for k, v in info.items() if k not in ("filled", "size"))
    print(f"wrote {args.out} ({info['size']}, {info['filled']} pixels filled; {times})")
    return 0


def check_frame_outputs(job, args: argparse.Namespace) -> None:
    """Every output of a single-frame command writable, with an extension its format has."""
    from ..core.files import check_writable
    from ..io.confidence import CONFIDENCE_SUFFIXES
    from ..io.depth import get_format

    fmt = get_format(job.out_format or job.input_format)
    check_writable(args.out, (".npy", ".pfm") if fmt.kind == "float" else (".png", ".pgm", ".tif", ".tiff"),
                   f"depth ({fmt.name})")
    for opt in ("save_mask", "save_preview"):
        if getattr(args, opt, None):
            check_writable(getattr(args, opt))
    if getattr(args, "save_confidence", None):
        check_writable(args.save_confidence, CONFIDENCE_SUFFIXES, "confidence")


def _folder(args: argparse.Namespace) -> int:
    from ..pipeline.folder import folder_pairs

    job = frame_job(args)
    pairs, unpaired = folder_pairs(args.rgb_dir, args.depth_dir, args.associations)
    if args.engine == "ray":
        from ..pipeline.ray_engine import run_dataset

        s = run_dataset(job, pairs, args.out_dir, unpaired=unpaired,
                        workers=None if args.workers == 1 else args.workers,  # default: one actor per CPU
                        address=args.address, num_gpus_per_worker=args.num_gpus_per_worker or 0.0,
                        progress=not args.quiet, debug=args.debug, connect_timeout=args.connect_timeout)
        extra = f"; {s.skipped} already complete (verified), skipped" if s.skipped else ""
        print(f"{s.written} of {s.total} frames written to {Path(args.out_dir).absolute()} in {s.seconds:.1f} s "
              f"({s.running_frames_per_second:.2f} frames/s once the {s.workers} Ray workers ran, "
              f"{s.frames_per_second:.2f} with their {s.startup_seconds:.1f} s start-up{extra}); manifest {s.manifest}")
        report_leftovers(s.unpaired, s.failed)
        return s.exit_status
    from ..pipeline.folder import repair_folder

    s = repair_folder(job, pairs, args.out_dir, workers=args.workers, progress=not args.quiet, debug=args.debug)
    print(f"{s.written} of {s.total} frames written to {s.out_dir} ({s.frames_per_second:.2f} frames/s)")
    report_leftovers(unpaired, s.failed)
    return EXIT_FAILED if s.failed else 0


