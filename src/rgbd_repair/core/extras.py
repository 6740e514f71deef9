"""The optional extras, imported through one loader that names the ``pip install`` bringing each.

Open3D, Ray, pyrealsense2, rosbags, the Rerun SDK and ONNX Runtime are imported here on first
use, never at the top of a module, so that the command line starts at once and a missing extra is
one line: what needs it and the ``pip install`` that brings it.
"""

from __future__ import annotations

import importlib
import importlib.util

from .errors import RgbdError

__all__ = ["EXTRAS", "require", "available", "open3d", "ray"]

# top-level module -> (the package's extra, the PyPI name)
EXTRAS = {"pyrealsense2": ("recordings", "pyrealsense2"), "rosbags": ("recordings", "rosbags"),
          "open3d": ("mesh", "open3d"), "rerun": ("viewer", "rerun-sdk"), "ray": ("ray", "ray"),
          "onnxruntime": ("", "onnxruntime"), "onnx": ("", "onnx")}


def require(module: str, needed_for: str = "this"):
    """Import an optional dependency, or raise the one line naming the extra that brings it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        top = module.split(".")[0]
        extra, pip = EXTRAS.get(top, ("all", top))
        why = "" if isinstance(e, ModuleNotFoundError) and (e.name or "").split(".")[0] == top else f" (importing it failed: {e})"
        how = f"pip install 'rgbd-repair[{extra}]' (or pip install {pip})" if extra else f"pip install {pip}"
        raise RgbdError(f"{needed_for} needs {pip}: {how}{why}") from None


def available(module: str) -> bool:
    """Whether an optional dependency is installed (found, not imported)."""
    return importlib.util.find_spec(module) is not None


def open3d():
    """Open3D (the 'mesh' extra): meshes, TSDF fusion, odometry, Open3D point clouds."""
    o3d = require("open3d", "meshes and fusion")
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # its warnings are not the user's to read
    return o3d


def ray():
    """Ray (the 'ray' extra): ``--engine ray``."""
    return require("ray", "--engine ray")
