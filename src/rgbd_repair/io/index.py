"""The shared frames' ``index.csv``: one :class:`Frame` a row."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import RgbdError
from .depth import read_depth
from .images import read_rgb


@dataclass(frozen=True)
class Frame:
    """One row of ``index.csv``: a frame's files, depth format, intrinsics and split."""

    source: str
    split: str
    frame: str
    rgb_path: Path
    depth_path: Path
    depth_format: str
    fx: float  # NaN where the index gives no intrinsics (Middlebury)
    fy: float
    cx: float
    cy: float
    registered: bool
    holes: bool  # False only where the index says "no" (dense references)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    @property
    def key(self) -> str:
        return f"{self.source}/{self.frame}"

    def load(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rgb uint8 HxWx3, depth float32 metres)``."""
        return read_rgb(self.rgb_path), read_depth(self.depth_path, self.depth_format)


def _num(v: str) -> float:
    return float(v) if v and v.strip() else float("nan")


def read_index(data_dir: str | os.PathLike, source: str | None = None, split: str | None = None) -> list[Frame]:
    """Frames listed in ``<data_dir>/index.csv``, optionally filtered by source and split."""
    data_dir = Path(data_dir)
    index = data_dir / "index.csv"
    if not index.is_file():
        raise RgbdError(f"{index}: no index.csv in the data folder; pass the folder that holds it (e.g. ../shared/data)")
    frames = []
    with open(index, newline="") as fh:
        for row in csv.DictReader(fh):
            if source is not None and row["source"] != source:
                continue
            if split is not None and row["split"] != split:
                continue
            frames.append(
                Frame(
                    source=row["source"], split=row["split"], frame=row["frame"],
                    rgb_path=data_dir / row["rgb"], depth_path=data_dir / row["depth"],
                    depth_format=row["depth_format"],
                    fx=_num(row["fx"]), fy=_num(row["fy"]), cx=_num(row["cx"]), cy=_num(row["cy"]),
                    registered=row["registered"].strip().lower() == "yes",
                    holes=row["holes"].strip().lower() != "no",
                )
            )
    return frames
