"""rgbd-repair: fill holes, sharpen boundaries and raise the resolution of RGB-D camera frames."""

__version__ = "0.1.0"

from .errors import RgbdError  # noqa: E402
from .repairer import Repairer, RepairResult  # noqa: E402
from .geometry import to_point_cloud  # noqa: E402

__all__ = ["__version__", "RgbdError", "Repairer", "RepairResult", "to_point_cloud"]
