"""rgbd-repair: fill holes, sharpen boundaries and raise the resolution of RGB-D camera frames.

The package imports PyTorch only when its networks are first used (``Repairer``,
``to_point_cloud`` are loaded on first access), so that the command line starts at once.
"""

__version__ = "0.1.0"

from .errors import RgbdError  # noqa: E402

__all__ = ["__version__", "RgbdError", "Repairer", "RepairResult", "to_point_cloud"]


def __getattr__(name: str):
    if name in ("Repairer", "RepairResult"):
        from . import repairer

        return getattr(repairer, name)
    if name == "to_point_cloud":
        from .geometry import to_point_cloud

        return to_point_cloud
    raise AttributeError(f"module 'rgbd_repair' has no attribute {name!r}")
