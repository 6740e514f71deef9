"""What every command shares: exit codes, the option groups, options turned into typed library arguments."""

from __future__ import annotations

import argparse
import sys

EXIT_USAGE = 2
EXIT_FAILED = 1


def model_opts(sp) -> None:
    sp.add_argument("--weights", default="default", help="shipped weight set name or a .safetensors path/folder (default: default)")
    sp.add_argument("--backend", default="torch", choices=["torch", "onnxruntime"], help="inference engine (default: torch)")


def grid_opt(sp) -> None:
    sp.add_argument("--lr-grid", default="center", choices=["center", "corner"],
                    help="where a low-resolution pixel sits: center (default; real low-resolution sensors, "
                         "resized images) or corner (every s-th pixel)")


def camera_opts(sp) -> None:
    sp.add_argument("--camera", help="camera preset: sets the depth format (and intrinsics for pointcloud); "
                                     "see 'rgbd-repair formats'")
    sp.add_argument("--depth-format", help="input depth format (default: the --camera's, else uint16_mm; "
                                           "see 'rgbd-repair formats')")


def input_opts(sp, required: bool = False) -> None:
    """--input and its topic options (rgbd_repair.io.recordings)."""
    sp.add_argument("--input", required=required, metavar="RECORDING",
                    help="a RealSense .db3/.bag, a ROS 1 .bag, a ROS 2 bag (folder, .db3, .mcap) or a TUM / "
                         "7-Scenes folder with poses (told apart by content); see docs/RECORDINGS.md")
    sp.add_argument("--depth-topic", help="bags: the depth sensor_msgs/Image topic (default: the one in 16UC1/32FC1)")
    sp.add_argument("--rgb-topic", help="bags: the colour sensor_msgs/Image topic (default: the one in rgb8/bgr8)")
    sp.add_argument("--info-topic", help="bags: the sensor_msgs/CameraInfo topic (default: the one beside the depth)")


def recording_opts(sp, fuse: bool = False) -> None:
    """--input and its topic options (:func:`input_opts`), --rerun, --temporal."""
    input_opts(sp, required=fuse)
    sp.add_argument("--rerun", metavar="FILE.rrd", help="also log colour, raw and repaired depth and the camera "
                                                       "to a Rerun recording (needs the 'viewer' extra)")
    sp.add_argument("--temporal", action=argparse.BooleanOptionalAction, default=None,
                    help="sequences: weigh each frame's fills with the previous output re-projected with the poses "
                         "(Open3D RGB-D odometry where the input has none), by their expected errors: the default "
                         "wherever the input has its camera's intrinsics and poses or Open3D; --no-temporal repairs "
                         "each frame alone; see docs/RECORDINGS.md")
    sp.add_argument("--refine-poses", action="store_true",
                    help="temporal repair: refine the input's poses frame to frame with Open3D RGB-D odometry "
                         "started at them (external poses such as motion capture; slower)")


def open_input(args: argparse.Namespace):
    """The recording of --input and its topic options; a bag or RealSense recording without the
    'recordings' extra is one line naming it."""
    from ..core.extras import require
    from ..io.recordings import open_recording

    rec = open_recording(args.input, args.depth_topic, args.rgb_topic, args.info_topic, camera=args.camera,
                         depth_format=args.depth_format)
    if rec.kind in ("ros1", "ros2", "realsense"):
        require("pyrealsense2" if rec.kind == "realsense" else "rosbags", f"reading a {rec.kind} recording")
    return rec


def repair_options(args: argparse.Namespace, progress: bool = False):
    """The command's options as :class:`rgbd_repair.pipeline.RepairOptions`: the one way every command
    builds its Repairer (:func:`rgbd_repair.pipeline.build_repairer`)."""
    from ..pipeline.options import RepairOptions

    return RepairOptions(weights=str(args.weights), backend=getattr(args, "backend", "torch"),
                         camera=getattr(args, "camera", None) or None,
                         drop_outliers=bool(getattr(args, "drop_outliers", False)),
                         max_error=getattr(args, "max_error", None),
                         confidence=bool(getattr(args, "save_confidence", None)), progress=progress)


def depth_format(args: argparse.Namespace) -> str:
    """--depth-format if given, else the --camera preset's, else 16-bit millimetres."""
    from ..pipeline.options import input_depth_format

    return input_depth_format(getattr(args, "depth_format", None), getattr(args, "camera", None))


def report_leftovers(unpaired: list[str], failed: list[tuple[str, str]]) -> None:
    """Folder mode's files without a partner and its failed frames, on stderr."""
    if unpaired:
        n = len(unpaired)
        print(f"{n} file{'s' if n != 1 else ''} without a partner {'were' if n != 1 else 'was'} not processed:",
              file=sys.stderr)
        for line in unpaired:
            print(f"  {line}", file=sys.stderr)
    if failed:
        print(f"{len(failed)} failed:", file=sys.stderr)
        for stem, msg in failed:
            print(f"  {stem}: {msg}", file=sys.stderr)
