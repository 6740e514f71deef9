"""``rgbd_repair.recordings``: the public name of :mod:`rgbd_repair.io.recordings` (``open_recording``,
``read_frames``, ``RecordedFrame`` ...) and of :func:`rgbd_repair.pipeline.sequence.repair_recording`."""

from .io.recordings import *  # noqa: F401,F403
from .io.recordings import __all__ as _reading
from .pipeline.sequence import repair_recording

__all__ = [*_reading, "repair_recording"]
