"""The core: errors, cameras, intrinsics and geometry, pixel grids and resampling, atomic files, the optional extras' loader."""

from .cameras import CAMERAS, FORMAT_NAMES, Camera, get_camera
from .errors import RgbdError
from .extras import require
from .files import write_bytes_atomic

__all__ = ['Camera', 'CAMERAS', 'FORMAT_NAMES', 'get_camera', 'RgbdError', 'require', 'write_bytes_atomic', 'Intrinsics', 'INTRINSICS_PRESETS', 'load_intrinsics', 'to_point_cloud', 'reproject_depth', 'DOWNSAMPLERS', 'GRIDS', 'check_grid', 'lr_size', 'downsample', 'upsample', 'upsample_torch', 'joint_bilateral_upsample_torch', 'joint_bilateral_taps', 'JBU_TAPS', 'regrid']


# geometry (OpenCV) and sampling (PyTorch) load on first use, so that the command line starts at once
_LAZY = {'DOWNSAMPLERS': 'sampling', 'GRIDS': 'sampling', 'check_grid': 'sampling', 'lr_size': 'sampling', 'downsample': 'sampling', 'upsample': 'sampling', 'upsample_torch': 'sampling', 'joint_bilateral_upsample_torch': 'sampling', 'joint_bilateral_taps': 'sampling', 'JBU_TAPS': 'sampling', 'regrid': 'sampling', 'Intrinsics': 'geometry', 'INTRINSICS_PRESETS': 'geometry', 'load_intrinsics': 'geometry', 'to_point_cloud': 'geometry', 'reproject_depth': 'geometry'}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
