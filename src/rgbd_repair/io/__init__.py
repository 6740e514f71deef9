"""Reading and writing frames: depth formats in the file's own units, colour images, the shared index, PLY files; recordings in :mod:`rgbd_repair.io.recordings`."""

from ..core.files import write_bytes_atomic
from . import recordings
from .confidence import write_error
from .depth import (
                    MIDDLEBURY_FOCAL_BASELINE_MM,
                    PRESETS,
                    DepthFormat,
                    format_names,
                    get_format,
                    read_depth,
                    read_depth_raw,
                    validate_depth,
                    write_depth,
)
from .images import check_pair, read_rgb, write_rgb
from .index import Frame, read_index
from .ply import write_ply

__all__ = ['write_error', 'MIDDLEBURY_FOCAL_BASELINE_MM', 'read_depth_raw', 'write_bytes_atomic', 'DepthFormat', 'PRESETS', 'get_format', 'format_names', 'read_depth', 'write_depth', 'validate_depth', 'read_rgb', 'write_rgb', 'check_pair', 'Frame', 'read_index', 'write_ply', 'recordings']
