"""The ``rgbd-repair`` command line.

Every failure the user can fix is one line on stderr (``error: <file>: <problem>; <fix>``) and
exit status 2; ``--debug`` shows the traceback instead. A frame's outputs are written only once
all of them are computed, each atomically, and removed again if a later one cannot be written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from . import __version__
from .errors import RgbdError

EXIT_USAGE = 2
EXIT_FAILED = 1

_EPILOG = {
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
    "pointcloud": """examples:
  rgbd-repair pointcloud --rgb color.png --depth repaired.png --camera kinect_v1 --out cloud.ply
  rgbd-repair pointcloud --rgb c.png --depth d.png --intrinsics cam.json --out cloud.ply --mesh mesh.ply
  rgbd-repair pointcloud --rgb c.png --depth d.png --fx 525 --fy 525 --cx 319.5 --cy 239.5 --out cloud.ply""",
    "demo": """examples:
  rgbd-repair demo                 # writes into ./rgbd-repair-demo
  rgbd-repair demo --out /tmp/demo""",
    "export": """examples:
  rgbd-repair export --model completion --out completion.onnx
  rgbd-repair export --model cascade --scale 4 --out cascade_x4.onnx""",
    "train": """examples:
  rgbd-repair train completion --data ../shared/data --out runs/completion --config configs/paper/completion_default.json
  rgbd-repair train sr --data ../shared/data --out runs/sr_x4 --resume
  torchrun --nproc_per_node 2 -m rgbd_repair.cli train completion --data ../shared/data --out runs/ddp""",
    "formats": """examples:
  rgbd-repair formats""",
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
  rgbd-repair bench --worst-case --json               # noise, random colour, 90% holes, one valid pixel""",
}


# ----------------------------------------------------------------------------- helpers


def _repairer(args):
    from .repairer import Repairer

    extra = {}
    if getattr(args, "max_error", None) is not None:
        extra["max_error"] = args.max_error
    if getattr(args, "save_confidence", None):
        extra["confidence"] = True
    if getattr(args, "camera", None):  # the error bound's calibration for that kind of sensor
        from .cameras import get_camera

        extra["camera_kind"] = get_camera(args.camera).kind or None
    return Repairer.from_pretrained(args.weights, backend=args.backend,
                                    outliers="drop" if getattr(args, "drop_outliers", False) else "keep",
                                    progress=not getattr(args, "quiet", True) and not getattr(args, "rgb_dir", None),
                                    **extra)


def _depth_format(args) -> str:
    """--depth-format if given, else the --camera preset's, else 16-bit millimetres."""
    if getattr(args, "depth_format", None):
        return args.depth_format
    if getattr(args, "camera", None):
        from .cameras import get_camera

        return get_camera(args.camera).depth_format
    return "uint16_mm"


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _refuse_overwrite(outputs: list[Path], inputs: list[Path]) -> None:
    for o in outputs:
        for i in inputs:
            if _same_file(o, i):
                raise RgbdError(f"{o}: is an input file; refusing to overwrite it, choose another output name")


def _write_all(writes: list[tuple[Path, callable]]) -> None:
    """Run every write; if one fails, remove the ones already written for this frame."""
    done: list[Path] = []
    try:
        for path, fn in writes:
            fn(path)
            done.append(path)
    except BaseException:
        for p in done:
            try:
                p.unlink()
            except OSError:
                pass
        raise


def _mask_png(path: Path, mask) -> None:
    import cv2
    import numpy as np

    from .io import write_bytes_atomic

    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    write_bytes_atomic(path, buf.tobytes())


def write_error(path: Path, error) -> None:
    """The expected error of each fill: 16-bit millimetres in a PNG (at most 65.5 m; 0 at
    measured pixels), float32 metres in a ``.npy`` or ``.pfm``; atomically."""
    import numpy as np

    from .io import write_depth

    path = Path(path)
    if path.suffix.lower() in (".npy", ".pfm"):
        write_depth(path, error.astype(np.float32), "float_m")
    elif path.suffix.lower() == ".png":
        write_depth(path, np.minimum(error, 65.0).astype(np.float32), "uint16_mm")
    else:
        raise RgbdError(f"{path}: the confidence is written as .png (16-bit mm), .npy or .pfm (float metres); "
                        "choose one of those extensions")


def _process_frame(args, rep, rgb_path: Path, depth_path: Path, out: Path, mask_out: Path | None,
                   preview_out: Path | None, confidence_out: Path | None = None) -> dict:
    from .io import check_pair, get_format, read_depth, read_rgb, write_depth, write_rgb

    fmt = get_format(_depth_format(args))
    out_fmt = get_format(args.out_format) if args.out_format else fmt
    _refuse_overwrite([p for p in (out, mask_out, preview_out, confidence_out) if p], [rgb_path, depth_path])
    rgb = read_rgb(rgb_path)
    depth = read_depth(depth_path, fmt)
    cmd = args.command
    keep = args.keep_measured
    s = args.scale or 1
    if cmd != "upsample" and not (cmd == "repair" and s > 1 and rgb.shape[:2] != depth.shape):
        check_pair(rgb, depth, rgb_path, depth_path)
    try:
        if cmd == "upsample":
            res = rep.upsample(rgb, depth, args.scale, keep_measured=keep, grid=args.lr_grid)
        elif cmd == "repair":
            res = rep.repair(rgb, depth, scale=args.scale, keep_measured=keep, grid=args.lr_grid)
        else:
            res = getattr(rep, cmd)(rgb, depth, keep_measured=keep)
    except RgbdError as e:  # the Repairer works on arrays: name the file
        raise RgbdError(f"{depth_path}: {e}") from None
    # estimates the output format cannot hold are clipped into its range; measured values never
    estimated = None if res.measured is None else ~res.measured
    if estimated is None:
        import numpy as np

        estimated = np.ones(res.depth.shape, bool)
    writes = [(out, lambda p: write_depth(p, res.depth, out_fmt, estimated))]
    if mask_out:
        writes.append((mask_out, lambda p: _mask_png(p, res.filled)))
    if confidence_out and res.error is not None:
        writes.append((confidence_out, lambda p: write_error(p, res.error)))
    if preview_out:
        from .preview import depth_panel

        panel = depth_panel(res.rgb, depth, res.depth, res.filled,
                            raw_title="input depth" if res.scale == 1 else f"input depth (1/{res.scale})",
                            error=res.error)
        writes.append((preview_out, lambda p: write_rgb(p, panel)))
    _write_all(writes)
    return {"filled": int(res.filled.sum()), "size": f"{res.depth.shape[1]}x{res.depth.shape[0]}", **res.timings_ms}


def _pairs_from_dirs(args) -> list[tuple[str, Path, Path]]:
    exts = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff", ".npy", ".pfm"}
    if args.associations:
        assoc = Path(args.associations)
        if not assoc.is_file():
            raise RgbdError(f"{assoc}: no such association file")
        root = assoc.parent
        pairs = []
        for n, line in enumerate(assoc.read_text().splitlines(), 1):
            if not line.strip() or line.startswith("#"):
                continue
            parts = line.split()
            if len(parts) < 4:
                raise RgbdError(f"{assoc}:{n}: expected 'ts rgb_path ts depth_path' (TUM associate.py output)")
            rgb_dir = Path(args.rgb_dir) if args.rgb_dir else root
            depth_dir = Path(args.depth_dir) if args.depth_dir else root
            pairs.append((Path(parts[3]).stem, rgb_dir / parts[1], depth_dir / parts[3]))
        return pairs
    rgb_dir, depth_dir = Path(args.rgb_dir), Path(args.depth_dir)
    for d in (rgb_dir, depth_dir):
        if not d.is_dir():
            raise RgbdError(f"{d}: no such folder")
    rgbs = {p.stem: p for p in sorted(rgb_dir.iterdir()) if p.suffix.lower() in exts}
    depths = {p.stem: p for p in sorted(depth_dir.iterdir()) if p.suffix.lower() in exts}
    common = sorted(set(rgbs) & set(depths))
    if not common:
        raise RgbdError(f"{rgb_dir} and {depth_dir}: no files with the same name stem; pair them or pass --associations")
    args.unpaired = [f"{rgbs[s]} (no depth file {s}.*)" for s in sorted(set(rgbs) - set(depths))] + \
                    [f"{depths[s]} (no colour file {s}.*)" for s in sorted(set(depths) - set(rgbs))]
    return [(s, rgbs[s], depths[s]) for s in common]


def _out_suffix(args) -> str:
    from .io import get_format

    fmt = get_format(args.out_format or _depth_format(args))
    return ".npy" if fmt.kind == "float" else ".png"


def cmd_frames(args) -> int:
    """repair / complete / refine / upsample, on one frame or a folder."""
    if getattr(args, "input", None):  # a recording or a sequence folder (rgbd_repair.recordings)
        from .recordings import run_repair_command

        return run_repair_command(args)
    if getattr(args, "temporal", False):
        raise RgbdError("--temporal needs a sequence in order, with its camera: give it as --input (a recording or a "
                        "TUM / 7-Scenes folder)")
    if args.command in ("upsample",) and not args.scale:
        raise RgbdError("upsample needs --scale (2, 4 or 8)")
    if args.engine != "ray" and (args.address or args.num_gpus_per_worker):
        raise RgbdError("--address and --num-gpus-per-worker are options of the Ray engine; add --engine ray")
    folder = args.rgb_dir or args.depth_dir or args.associations
    if folder:
        if not args.out_dir:
            raise RgbdError("folder mode needs --out-dir")
        if args.engine == "ray":
            from .batch import run_folder_ray

            return run_folder_ray(args)
        return _run_folder(args)
    if args.engine == "ray":
        raise RgbdError("--engine ray runs folder mode; give --rgb-dir/--depth-dir/--out-dir or --associations")
    for name in ("rgb", "depth", "out"):
        if not getattr(args, name):
            raise RgbdError(f"give --{name} (or --rgb-dir/--depth-dir/--out-dir for a folder)")
    for name in ("rgb", "depth"):
        p = Path(getattr(args, name))
        if not p.is_file():
            raise RgbdError(f"{p}: no such file; check --{name}")
    rep = _repairer(args)
    info = _process_frame(args, rep, Path(args.rgb), Path(args.depth), Path(args.out),
                          Path(args.save_mask) if args.save_mask else None,
                          Path(args.save_preview) if args.save_preview else None,
                          Path(args.save_confidence) if getattr(args, "save_confidence", None) else None)
    times = ", ".join(f"{k} {v:.0f} ms" for k, v in info.items() if k not in ("filled", "size"))
    print(f"wrote {args.out} ({info['size']}, {info['filled']} pixels filled; {times})")
    return 0


_WORKER: dict = {}


def _init_worker(args, threads: int) -> None:
    """Folder mode with --workers: each process loads its own weights once."""
    import torch

    torch.set_num_threads(threads)
    _WORKER.update(args=args, rep=_folder_repairer(args))


def _folder_repairer(args):
    return _repairer(args)


def prepare_out_dir(out_dir: Path) -> Path:
    """Folder mode's output folder, created and checked writable (one clear error otherwise)."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RgbdError(f"{out_dir}: cannot create the output folder ({e.strerror}); choose another --out-dir") from None
    if not os.access(out_dir, os.W_OK):
        raise RgbdError(f"{out_dir}: the output folder is not writable; choose another --out-dir")
    return out_dir


def folder_outputs(args, stem: str) -> tuple[Path, Path | None, Path | None]:
    """Folder mode's files for frame ``stem``: the depth, the filled mask and the preview (None when off)."""
    out_dir = Path(args.out_dir)
    return (out_dir / f"{stem}{_out_suffix(args)}",
            out_dir / f"{stem}_filled.png" if args.save_mask else None,
            out_dir / f"{stem}_preview.png" if args.save_preview else None)


def _folder_job(stem: str, rgb_path: Path, depth_path: Path) -> tuple[str, str | None]:
    """One frame of folder mode; returns (stem, None) or (stem, the one-line reason it failed)."""
    args, rep = _WORKER["args"], _WORKER["rep"]
    out, mask_out, prev_out = folder_outputs(args, stem)
    conf_out = Path(args.out_dir) / f"{stem}_error.png" if getattr(args, "save_confidence", None) else None
    try:
        _process_frame(args, rep, rgb_path, depth_path, out, mask_out, prev_out, conf_out)
    except RgbdError as e:
        return stem, str(e)
    except Exception as e:  # a frame that breaks anything else is reported and skipped too
        if args.debug:
            raise
        return stem, f"{type(e).__name__}: {e}"
    return stem, None


def _run_folder(args) -> int:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing as mp

    from tqdm import tqdm

    pairs = _pairs_from_dirs(args)
    out_dir = prepare_out_dir(Path(args.out_dir))
    workers = max(1, args.workers)
    failures: list[tuple[str, str]] = []
    t0 = time.time()
    bar = tqdm(total=len(pairs), unit="frame", desc=args.command, disable=args.quiet)

    def done(stem: str, err: str | None) -> None:
        if err is not None:
            failures.append((stem, err))
            bar.write(f"skipped {stem}: {err}")
        bar.update(1)

    if workers == 1:
        _WORKER.update(args=args, rep=_folder_repairer(args))
        for pair in pairs:
            done(*_folder_job(*pair))
    else:  # one process per worker, the cores shared between them
        threads = max(1, (os.cpu_count() or workers) // workers)
        with ProcessPoolExecutor(workers, mp.get_context("spawn"), _init_worker, (args, threads)) as pool:
            for fut in as_completed([pool.submit(_folder_job, *pair) for pair in pairs]):
                done(*fut.result())
        failures.sort()
    bar.close()
    n_ok = len(pairs) - len(failures)
    dt = time.time() - t0
    print(f"{n_ok} of {len(pairs)} frames written to {out_dir} ({n_ok / max(dt, 1e-9):.2f} frames/s)")
    unpaired = getattr(args, "unpaired", [])
    if unpaired:
        print(f"{len(unpaired)} files without a partner were not processed:", file=sys.stderr)
        for line in unpaired:
            print(f"  {line}", file=sys.stderr)
    if failures:
        print(f"{len(failures)} failed:", file=sys.stderr)
        for stem, msg in failures:
            print(f"  {stem}: {msg}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def cmd_pointcloud(args) -> int:
    from .geometry import INTRINSICS_PRESETS, Intrinsics, load_intrinsics, poisson_mesh, to_point_cloud, write_ply
    from .io import check_pair, read_depth, read_rgb

    from .cameras import get_camera

    if args.weights is not None:
        raise RgbdError("pointcloud runs no network, so --weights does not apply; repair the frame first "
                        "(rgbd-repair repair --weights NAME ...), then back-project the result")
    out = Path(args.out)
    _refuse_overwrite([out] + ([Path(args.mesh)] if args.mesh else []), [Path(args.rgb), Path(args.depth)])
    cam = get_camera(args.camera) if args.camera else None
    depth = read_depth(args.depth, _depth_format(args))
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
        from .geometry import _open3d

        _open3d()  # say how to install Open3D before writing anything
    write_ply(out, pts, cols)
    msg = f"wrote {out} ({len(pts)} points, fx={intr.fx:g} fy={intr.fy:g} cx={intr.cx:g} cy={intr.cy:g})"
    if args.mesh:
        n = poisson_mesh(pts, cols, args.mesh)
        msg += f" and {args.mesh} ({n} triangles)"
    print(msg)
    return 0


def cmd_demo(args) -> int:
    from .geometry import to_point_cloud, write_ply
    from .io import write_depth, write_rgb
    from .metrics import depth_errors
    from .preview import depth_panel
    from .repairer import Repairer
    from .synthetic import demo_frame

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame = demo_frame()
    rep = Repairer.from_pretrained(args.weights, backend=args.backend)
    t = time.perf_counter()
    rep.repair(frame.rgb, frame.depth_raw)  # the first call pays one-time costs (allocator, kernels, graphs)
    first_ms = 1e3 * (time.perf_counter() - t)
    res = rep.repair(frame.rgb, frame.depth_raw)  # warm: what every later frame costs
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
        (files["filled pixels"], lambda p: _mask_png(p, res.filled)),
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
    _write_all(writes)
    print(f"rgbd-repair demo ({rep.name}): a rendered 640x480 room, {int(hidden.sum())} of {hidden.size} depth pixels missing")
    print(f"filled every hole in {sum(res.timings_ms.values()):.0f} ms a frame (warm; the first call took "
          f"{first_ms:.0f} ms); hidden-pixel RMSE {err['rmse'] * 100:.1f} cm against the rendered truth{line}")
    for k, p in files.items():
        print(f"  {k:30s} {p}")
    return 0


def cmd_export(args) -> int:
    from .export import Cascade, export_onnx
    from .models import GuidedSR
    from .weights import sr_key

    out = Path(args.out)
    if out.suffix.lower() != ".onnx":
        raise RgbdError(f"{out}: the output should end in .onnx")
    rep = _repairer(args)  # the refiner's settings belong to the weight set too
    if args.model == "refiner":
        model, kind = rep.modules["refiner"], "refiner"
    else:
        if args.model == "completion":
            model = rep.modules["completion"]
            kind = getattr(model, "graph_kind", "completion")
        elif args.model == "sr":
            key = rep.sr_module_key(args.scale, args.lr_grid)  # the network that serves --lr-grid input
            rep._runner(key)  # raises a clear error if that scale is not shipped
            model = rep.modules[key]
            kind = "sr_guided" if isinstance(model, GuidedSR) else "sr"
        else:
            sr = rep.modules.get(sr_key(args.scale)) if args.scale and args.scale > 1 else None
            if args.scale and args.scale > 1 and sr is None:
                rep._runner(sr_key(args.scale))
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


def cmd_train(args) -> int:
    from .training import load_config, train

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

    from .io import Frame
    from .training import adapt

    if args.input:  # a recording: every --every-th frame, the first --limit of them
        from .data import MemoryFrame
        from .recordings import open_recording

        rec = open_recording(args.input, depth_topic=args.depth_topic, rgb_topic=args.rgb_topic,
                             info_topic=args.info_topic, camera=args.camera, depth_format=args.depth_format)
        frames = []
        for i, fr in enumerate(rec.frames()):
            if i % max(args.every, 1) == 0:
                frames.append(MemoryFrame("adapt", fr.name or f"{fr.index:06d}", fr.rgb, fr.depth))
                if len(frames) >= args.limit:
                    break
    elif args.associations or (args.rgb_dir and args.depth_dir):  # a folder: --limit frames spread over it
        fmt = _depth_format(args)
        nan = float("nan")
        frames = [Frame(source="adapt", split="train", frame=stem, rgb_path=rgb, depth_path=depth, depth_format=fmt,
                        fx=nan, fy=nan, cx=nan, cy=nan, registered=True, holes=True)
                  for stem, rgb, depth in _pairs_from_dirs(args)]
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
    cal = summary.get("error_head")
    if cal and len(cal["knots"][0]) > 1:
        a = cal["5cm_after"]
        print(f"its error head's bound calibrated on the held-out frames ({cal['pixels']} hidden pixels): --max-error "
              f"0.05 keeps {a['kept']:.0%} of their fills, {a['within']:.0%} of those within 5 cm")
    elif cal:
        print("its error head's bound could not be calibrated on the held-out frames (too few of their fills within "
              "any bound); --max-error reads the head's own bound")
    return 0


def cmd_formats(args) -> int:
    from .cameras import CAMERAS, FORMAT_NAMES

    print("depth formats (--depth-format):")
    for n in FORMAT_NAMES:
        print(f"  {n}")
    print("cameras (--camera NAME sets the depth format and, where listed, the intrinsics):")
    for c in CAMERAS.values():
        intr = "fx {:g} fy {:g} cx {:g} cy {:g} at {}x{}".format(*c.intrinsics) if c.intrinsics else "no nominal intrinsics"
        print(f"  {c.name:15s} {c.depth_format:25s} {intr:45s} {c.note}")
    return 0


def cmd_evaluate(args) -> int:
    from .evaluation import run_evaluate

    return run_evaluate(args)


def cmd_bench(args) -> int:
    from .bench import run_bench_command

    return run_bench_command(args)


# ----------------------------------------------------------------------------- parser


def _version() -> str:
    """``rgbd-repair 0.1.0 (weights: default v19, realtime v14, paper v1)``: the package and the
    version of each shipped weight set, read from the registry without importing PyTorch."""
    try:
        reg = json.loads((Path(__file__).parent / "weights" / "registry.json").read_text())
        sets = ", ".join(f"{name} v{entry['version']}" for name, entry in reg.items())
    except (OSError, ValueError, KeyError, TypeError):
        sets = "registry unreadable"
    return f"rgbd-repair {__version__} (weights: {sets or 'none'})"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rgbd-repair", description=(
        "Repair raw RGB-D camera frames: fill depth holes, sharpen boundaries with the colour image, "
        "raise the resolution. Depth is read and written in the file's own units (--depth-format)."),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="run 'rgbd-repair COMMAND --help' for each command's options and examples")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    def add(name, help_):
        sp = sub.add_parser(name, help=help_, description=help_, epilog=_EPILOG.get(name),
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.add_argument("--debug", action="store_true", help="show the traceback of an error")
        return sp

    def model_opts(sp):
        sp.add_argument("--weights", default="default", help="shipped weight set name or a .safetensors path/folder (default: default)")
        sp.add_argument("--backend", default="torch", choices=["torch", "onnxruntime"], help="inference engine (default: torch)")

    def grid_opt(sp):
        sp.add_argument("--lr-grid", default="center", choices=["center", "corner"],
                        help="where a low-resolution pixel sits: center (default; real low-resolution sensors, "
                             "resized images) or corner (every s-th pixel)")

    def camera_opts(sp):
        sp.add_argument("--camera", help="camera preset: sets the depth format (and intrinsics for pointcloud); "
                                         "see 'rgbd-repair formats'")
        sp.add_argument("--depth-format", help="input depth format (default: the --camera's, else uint16_mm; "
                                               "see 'rgbd-repair formats')")

    for name, help_ in (("repair", "complete, refine and optionally super-resolve (--scale) a frame"),
                        ("complete", "fill the depth holes (measured pixels kept)"),
                        ("refine", "colour-guided joint bilateral refinement of depth"),
                        ("upsample", "guided depth super-resolution: colour at the target size, depth --scale times smaller")):
        sp = add(name, help_)
        sp.add_argument("--rgb", help="colour image (PNG/JPEG; RGBA and grayscale accepted)")
        sp.add_argument("--depth", help="depth image")
        sp.add_argument("--out", help="output depth file")
        sp.add_argument("--rgb-dir", help="folder mode: colour images, paired with depth by file stem")
        sp.add_argument("--depth-dir", help="folder mode: depth images")
        sp.add_argument("--out-dir", help="folder mode: output folder")
        sp.add_argument("--associations", help="folder mode: TUM-style association file (ts rgb ts depth)")
        if name == "repair":
            _recording_opts(sp)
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
                                 "error/NAME.png in a folder, and in the --rerun log); needs weights with an error head")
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
        sp.add_argument("--num-gpus-per-worker", type=float, default=0.0,
                        help="--engine ray: GPUs per actor (e.g. 1 or 0.5; default 0: CPU)")
        model_opts(sp)  # refine: the weight set's refiner settings (realtime: 5x5 window)
        sp.set_defaults(func=cmd_frames)

    sp = add("pointcloud", "back-project a frame to a coloured binary PLY point cloud (and a Poisson mesh)")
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

    sp = add("demo", "run the whole cascade on a built-in rendered frame and write the results")
    sp.add_argument("--out", default="rgbd-repair-demo", help="output folder (default: ./rgbd-repair-demo)")
    model_opts(sp)
    sp.set_defaults(func=cmd_demo)

    sp = add("export", "export a network (or the whole cascade) to ONNX with dynamic height and width")
    sp.add_argument("--model", required=True, choices=["completion", "refiner", "sr", "cascade"])
    sp.add_argument("--out", required=True)
    sp.add_argument("--scale", type=int, default=4, help="super-resolution scale for sr / cascade (cascade: 1 = none)")
    grid_opt(sp)  # --model sr: which pixel grid's network (weights with one network per grid)
    model_opts(sp)
    sp.set_defaults(func=cmd_export)

    sp = add("train", "train the completion or super-resolution network on the shared frames")
    sp.add_argument("task", choices=["completion", "sr", "error"],
                    help="completion, sr, or error (the error head of a completion network: config key completion)")
    sp.add_argument("--data", required=True, help="folder with index.csv (e.g. ../shared/data)")
    sp.add_argument("--out", required=True, help="run folder (config, checkpoint, log, best weights)")
    sp.add_argument("--config", help="JSON training config (see configs/)")
    sp.add_argument("--steps", type=int, help="override the number of steps")
    sp.add_argument("--resume", action="store_true", help="continue the run in --out exactly (with its own config.json unless --config)")
    sp.add_argument("--quiet", action="store_true")
    sp.set_defaults(func=cmd_train)

    sp = add("adapt", "fine-tune the completion network on your camera's own frames (no ground truth needed)")
    sp.add_argument("--rgb-dir", help="colour images of the camera, paired with depth by file stem")
    sp.add_argument("--depth-dir", help="depth images as the camera took them, holes and all")
    sp.add_argument("--associations", help="a TUM-style association file (ts rgb ts depth) instead of the folders")
    _input_opts(sp)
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

    sp = add("formats", "list the depth formats and camera presets")
    sp.set_defaults(func=cmd_formats)

    sp = add("evaluate", "score ours and the classical baselines on the shared frames (same frames, same holes)")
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

    sp = add("bench", "time each module against the machine's measured arithmetic floor")
    sp.add_argument("--size", default="640x480", help="output frame size WxH (default 640x480)")
    sp.add_argument("--weights", "--profile", dest="weights", default="default",
                    help="weight set name or path (default: default)")
    sp.add_argument("--backend", default="torch", choices=["torch", "onnxruntime"])
    sp.add_argument("--runs", type=int, default=15)
    sp.add_argument("--worst-case", action="store_true",
                    help="also time noisy depth, random colour, 90%% holes and a single valid pixel")
    sp.add_argument("--json", action="store_true", help="print JSON instead of the table")
    sp.set_defaults(func=cmd_bench)
    sp = add("fuse", "integrate a sequence into a TSDF volume (Open3D) and write the mesh and a point cloud")
    _recording_opts(sp, fuse=True)
    sp.add_argument("--out", required=True, help="output mesh (.ply); the point cloud goes beside it (*_cloud.ply)")
    camera_opts(sp)
    sp.add_argument("--repair", action=argparse.BooleanOptionalAction, default=True,
                    help="repair each frame before fusing it (default) or fuse the raw depth")
    sp.add_argument("--voxel", type=float, default=0.01, help="TSDF voxel size in metres (default 0.01)")
    sp.add_argument("--max-depth", type=float, default=4.0, help="ignore depth beyond this many metres (default 4)")
    sp.add_argument("--odometry", action="store_true",
                    help="track the camera with Open3D's RGB-D odometry even where the input has poses")
    sp.add_argument("--max-error", type=float, metavar="METRES",
                    help="fuse only the fills whose 90%% error bound is at most this (e.g. 0.05: a map as accurate as "
                         "the raw frames, more complete); needs weights with an error head")
    sp.add_argument("--limit", type=int, help="fuse at most this many frames")
    sp.add_argument("--quiet", action="store_true")
    model_opts(sp)
    sp.set_defaults(func=cmd_fuse)
    return p


def _input_opts(sp, required: bool = False) -> None:
    """--input and its topic options (rgbd_repair.recordings)."""
    sp.add_argument("--input", required=required, metavar="RECORDING",
                    help="a RealSense .db3/.bag, a ROS 1 .bag, a ROS 2 bag (folder, .db3, .mcap) or a TUM / "
                         "7-Scenes folder with poses (told apart by content); see docs/RECORDINGS.md")
    sp.add_argument("--depth-topic", help="bags: the depth sensor_msgs/Image topic (default: the one in 16UC1/32FC1)")
    sp.add_argument("--rgb-topic", help="bags: the colour sensor_msgs/Image topic (default: the one in rgb8/bgr8)")
    sp.add_argument("--info-topic", help="bags: the sensor_msgs/CameraInfo topic (default: the one beside the depth)")


def _recording_opts(sp, fuse: bool = False) -> None:
    """--input and its topic options (:func:`_input_opts`), --rerun, --temporal."""
    _input_opts(sp, required=fuse)
    sp.add_argument("--rerun", metavar="FILE.rrd", help="also log colour, raw and repaired depth and the camera "
                                                       "to a Rerun recording (needs the 'viewer' extra)")
    sp.add_argument("--temporal", action="store_true",
                    help="sequences: weigh each frame's fills with the previous output re-projected with the poses "
                         "(Open3D RGB-D odometry where the input has none), by their expected errors; see "
                         "docs/RECORDINGS.md")
    sp.add_argument("--refine-poses", action="store_true",
                    help="with --temporal: refine the input's poses frame to frame with Open3D RGB-D odometry "
                         "started at them (external poses such as motion capture; slower)")


def cmd_fuse(args) -> int:
    from .fusion import run_fuse_command

    return run_fuse_command(args)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return EXIT_USAGE
    try:
        if getattr(args, "refine_poses", False) and not args.temporal:  # repair and fuse alike
            raise RgbdError("--refine-poses refines the poses --temporal warps with; add --temporal")
        return args.func(args)
    except RgbdError as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        return 0
    except MemoryError:
        print("error: out of memory; process a smaller frame or crop it", file=sys.stderr)
        return EXIT_FAILED
    except Exception as e:  # noqa: BLE001 - last resort: one line, no traceback
        if args.debug:
            raise
        print(f"error: unexpected {type(e).__name__}: {e} (rerun with --debug for the traceback)", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
