"""rgbd-repair: fill holes, sharpen boundaries and raise the resolution of RGB-D camera frames.

The package is laid out by domain: :mod:`~rgbd_repair.core`, :mod:`~rgbd_repair.io` (and
:mod:`~rgbd_repair.io.recordings`), :mod:`~rgbd_repair.classical`, :mod:`~rgbd_repair.nn`,
:mod:`~rgbd_repair.pipeline`, :mod:`~rgbd_repair.reconstruction`, :mod:`~rgbd_repair.data`,
:mod:`~rgbd_repair.training`, :mod:`~rgbd_repair.evaluation`, :mod:`~rgbd_repair.viz` and the
command line, :mod:`~rgbd_repair.cli`. It imports PyTorch only when its networks are first used
(``Repairer`` and ``to_point_cloud`` load on first access), so that the command line starts at once.
"""

from .core.errors import RgbdError
from .core.version import __version__

__all__ = ["__version__", "RgbdError", "Repairer", "RepairResult", "to_point_cloud"]


def __getattr__(name: str):
    if name in ("Repairer", "RepairResult"):
        from .pipeline import repairer

        return getattr(repairer, name)
    if name == "to_point_cloud":
        from .core.geometry import to_point_cloud

        return to_point_cloud
    raise AttributeError(f"module 'rgbd_repair' has no attribute {name!r}")
