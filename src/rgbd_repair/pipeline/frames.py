"""One frame's files repaired: read, repair, and every output written atomically or none.

:class:`FrameJob` holds what decides a frame's outputs (the command, the repair options, the
formats, the pixel grid, which extra files); :func:`repair_frame_files` runs it on one pair of
files. Folder mode (:mod:`rgbd_repair.pipeline.folder`) and the Ray engine
(:mod:`rgbd_repair.pipeline.ray_engine`) run the same job on every frame of a folder.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import RgbdError
from ..core.files import write_all, write_bytes_atomic
from ..io.confidence import write_error
from ..io.depth import get_format, read_depth, write_depth
from ..io.images import check_pair, read_rgb, write_rgb
from ..viz.preview import depth_panel
from .options import RepairOptions, input_depth_format
from .repairer import Repairer

__all__ = ["COMMANDS", "FrameJob", "repair_frame_files", "write_mask", "refuse_overwrite"]

COMMANDS = ("repair", "complete", "refine", "upsample")


@dataclass(frozen=True)
class FrameJob:
    """``command``: repair, complete, refine or upsample; ``depth_format``: the input's (default:
    the camera preset's, else ``uint16_mm``); ``out_format``: the output's (default: the input's);
    ``scale`` and ``lr_grid``: super-resolution; ``keep_measured``: measured pixels kept exactly;
    ``save_mask`` / ``save_preview`` / ``save_confidence``: folder mode's extra files
    (``<stem>_filled.png``, ``<stem>_preview.png``, ``<stem>_error.png``)."""

    command: str = "repair"
    repair: RepairOptions = field(default_factory=RepairOptions)
    depth_format: str | None = None
    out_format: str | None = None
    scale: int = 1
    lr_grid: str = "center"
    keep_measured: bool = True
    save_mask: bool = False
    save_preview: bool = False
    save_confidence: bool = False

    def __post_init__(self) -> None:
        if self.command not in COMMANDS:
            raise RgbdError(f"command {self.command!r}: use {', '.join(COMMANDS)}")
        if self.command == "upsample" and self.scale in (None, 1):
            raise RgbdError("upsample needs --scale (2, 4 or 8)")
        if self.scale not in (1, 2, 4, 8):
            raise RgbdError(f"scale {self.scale}: use 1, 2, 4 or 8")
        if self.lr_grid not in ("center", "corner"):
            raise RgbdError(f"lr_grid {self.lr_grid!r}: use center or corner")

    @property
    def input_format(self) -> str:
        return input_depth_format(self.depth_format, self.repair.camera)

    @property
    def out_suffix(self) -> str:
        return ".npy" if get_format(self.out_format or self.input_format).kind == "float" else ".png"

    def outputs(self, out_dir: Path, stem: str) -> tuple[Path, Path | None, Path | None, Path | None]:
        """Folder mode's files for frame ``stem``: depth, filled mask, preview, confidence (None when off)."""
        return (out_dir / f"{stem}{self.out_suffix}",
                out_dir / f"{stem}_filled.png" if self.save_mask else None,
                out_dir / f"{stem}_preview.png" if self.save_preview else None,
                out_dir / f"{stem}_error{self.out_suffix}" if self.save_confidence else None)

    def settings(self) -> dict:
        """What decides an output's bytes (the Ray engine's manifest repairs a frame again when it changes)."""
        return {"command": self.command, "weights": str(self.repair.weights), "backend": self.repair.backend,
                "depth_format": self.input_format, "out_format": self.out_format, "scale": self.scale,
                "lr_grid": self.lr_grid, "keep_measured": self.keep_measured,
                "drop_outliers": self.repair.drop_outliers, "save_mask": self.save_mask,
                "save_preview": self.save_preview, "save_confidence": self.save_confidence,
                "max_error": self.repair.max_error}

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FrameJob":
        return cls(**{**d, "repair": RepairOptions(**d["repair"])})


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def refuse_overwrite(outputs: list[Path], inputs: list[Path]) -> None:
    """One clear error where an output would overwrite an input."""
    for o in outputs:
        for i in inputs:
            if _same_file(Path(o), Path(i)):
                raise RgbdError(f"{o}: is an input file; refusing to overwrite it, choose another output name")


def write_mask(path: Path, mask: np.ndarray) -> None:
    """A boolean mask as an 8-bit PNG (255 where set), atomically."""
    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    write_bytes_atomic(path, buf.tobytes())


def repair_frame_files(job: FrameJob, rep: Repairer, rgb_path: Path, depth_path: Path, out: Path,
                       mask_out: Path | None = None, preview_out: Path | None = None,
                       confidence_out: Path | None = None) -> dict:
    """Run ``job`` on one pair of files; returns the pixels filled, the size and the stage timings."""
    fmt = get_format(job.input_format)
    out_fmt = get_format(job.out_format) if job.out_format else fmt
    refuse_overwrite([p for p in (out, mask_out, preview_out, confidence_out) if p], [rgb_path, depth_path])
    rgb = read_rgb(rgb_path)
    depth = read_depth(depth_path, fmt)
    cmd, keep, s = job.command, job.keep_measured, job.scale or 1
    if cmd != "upsample" and not (cmd == "repair" and s > 1 and rgb.shape[:2] != depth.shape):
        check_pair(rgb, depth, rgb_path, depth_path)
    try:
        if cmd == "upsample":
            res = rep.upsample(rgb, depth, job.scale, keep_measured=keep, grid=job.lr_grid)
        elif cmd == "repair":
            res = rep.repair(rgb, depth, scale=job.scale, keep_measured=keep, grid=job.lr_grid)
        else:
            res = getattr(rep, cmd)(rgb, depth, keep_measured=keep)
    except RgbdError as e:  # the Repairer works on arrays: name the file
        raise RgbdError(f"{depth_path}: {e}") from None
    # estimates the output format cannot hold are clipped into its range; measured values never
    estimated = np.ones(res.depth.shape, bool) if res.measured is None else ~res.measured
    writes = [(out, lambda p: write_depth(p, res.depth, out_fmt, estimated))]
    if mask_out:
        writes.append((mask_out, lambda p: write_mask(p, res.filled)))
    if confidence_out and res.error is not None:
        writes.append((confidence_out, lambda p: write_error(p, res.error, res.filled)))
    if preview_out:
        panel = depth_panel(res.rgb, depth, res.depth, res.filled,
                            raw_title="input depth" if res.scale == 1 else f"input depth (1/{res.scale})",
                            error=res.error)
        writes.append((preview_out, lambda p: write_rgb(p, panel)))
    write_all(writes)
    return {"filled": int(res.filled.sum()), "size": f"{res.depth.shape[1]}x{res.depth.shape[0]}", **res.timings_ms}
