"""What a command asks of the Repairer, as typed options, and the one function that builds it."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.cameras import get_camera
from .repairer import Repairer

__all__ = ["RepairOptions", "build_repairer", "input_depth_format"]


@dataclass(frozen=True)
class RepairOptions:
    """The Repairer's options as the commands take them.

    ``weights``: a shipped set's name, a ``.safetensors`` file or a weight folder; ``camera``: a
    camera preset (``rgbd-repair formats``), whose kind picks the error bound's calibration;
    ``max_error``: leave a hole where a fill's 90 % bound is above it (metres); ``confidence``:
    compute the expected error of each fill; ``default_max_error``: the bound taken where
    ``max_error`` is None and the weights have an error head (``fuse``'s; weights without one then
    keep every fill); ``progress``: a bar over super-resolution tiles."""

    weights: str = "default"
    backend: str = "torch"
    device: str = "cpu"
    camera: str | None = None
    drop_outliers: bool = False
    max_error: float | None = None
    confidence: bool = False
    default_max_error: float | None = None
    progress: bool = False


def build_repairer(opts: RepairOptions, camera_kind: str | None = None) -> Repairer:
    """The Repairer for ``opts``; ``camera_kind`` (a recording's own, see
    :func:`rgbd_repair.io.recordings.camera_kind_of`) where ``opts.camera`` names none."""
    extra = {}
    if opts.max_error is not None:
        extra["max_error"] = opts.max_error
    if opts.confidence:
        extra["confidence"] = True
    kind = (get_camera(opts.camera).kind or None) if opts.camera else camera_kind
    if kind:
        extra["camera_kind"] = kind
    rep = Repairer.from_pretrained(opts.weights, backend=opts.backend, device=opts.device,
                                   outliers="drop" if opts.drop_outliers else "keep", progress=opts.progress,
                                   **extra)
    if opts.max_error is None and opts.default_max_error is not None and rep.judged:
        rep = rep.with_max_error(opts.default_max_error)
    return rep


def input_depth_format(depth_format: str | None, camera: str | None) -> str:
    """The input's depth format: ``depth_format`` if given, else the camera preset's, else 16-bit millimetres."""
    if depth_format:
        return depth_format
    if camera:
        return get_camera(camera).depth_format
    return "uint16_mm"
