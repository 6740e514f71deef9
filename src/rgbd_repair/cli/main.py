"""The ``rgbd-repair`` command line: the parser, assembled from one module per command group, and ``main``.

Every failure the user can fix is one line on stderr (``error: <file>: <problem>; <fix>``) and
exit status 2; ``--debug`` shows the traceback instead. A frame's outputs are written only once
all of them are computed, each atomically, and removed again if a later one cannot be written.
The command modules import the library inside their commands, so that ``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from ..core.errors import RgbdError
from ..core.version import __version__
from .common import EXIT_FAILED, EXIT_USAGE
from .evaluate import add_parsers as add_evaluate
from .frames import add_parsers as add_frames
from .models import add_parsers as add_models
from .pointcloud import add_parsers as add_pointcloud
from .sequences import add_parsers as add_sequences
from .train import add_parsers as add_train

__all__ = ["build_parser", "main"]


def _version() -> str:
    """``rgbd-repair 0.1.0 (weights: default v19, realtime v14, paper v1)``: the package and the
    version of each shipped weight set, read from the registry without importing PyTorch."""
    try:
        reg = json.loads((Path(__file__).resolve().parents[1] / "weights" / "registry.json").read_text())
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

    def add(name: str, help_: str, epilog: str | None = None):
        sp = sub.add_parser(name, help=help_, description=help_, epilog=epilog,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.add_argument("--debug", action="store_true", help="show the traceback of an error")
        return sp

    # the order of 'rgbd-repair --help': repair/complete/refine/upsample, pointcloud, demo/export/formats,
    # train/adapt, evaluate/bench, fuse
    for add_group in (add_frames, add_pointcloud, add_models, add_train, add_evaluate, add_sequences):
        add_group(add)
    return p


def _terminated(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        # a kill (SIGTERM) stops a command as Ctrl-C does
        signal.signal(signal.SIGTERM, _terminated)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return EXIT_USAGE
    try:
        if getattr(args, "refine_poses", False) and args.temporal is False:  # repair and fuse alike
            raise RgbdError("--refine-poses refines the poses --temporal warps with; drop --no-temporal")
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
