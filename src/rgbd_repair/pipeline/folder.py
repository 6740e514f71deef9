"""Folder mode: every frame of a folder pair (or a TUM association file) through one :class:`FrameJob`.

A frame that fails is reported and skipped; the others are written. ``workers`` > 1 runs the frames
in that many processes, each loading the weights once. The Ray engine
(:mod:`rgbd_repair.pipeline.ray_engine`) runs the same :class:`FrameWorker` in its actors.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from ..core.errors import RgbdError
from .frames import FrameJob, repair_frame_files
from .options import build_repairer
from .repairer import Repairer

__all__ = ["IMAGE_SUFFIXES", "FolderSummary", "FrameWorker", "folder_pairs", "prepare_out_dir", "repair_folder"]

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff", ".npy", ".pfm"}


def folder_pairs(rgb_dir: str | os.PathLike | None = None, depth_dir: str | os.PathLike | None = None,
                 associations: str | os.PathLike | None = None) -> tuple[list[tuple[str, Path, Path]], list[str]]:
    """The frames ``(stem, rgb, depth)`` of a folder pair (paired by file stem) or of a TUM association
    file (``ts rgb ts depth``; paths relative to ``rgb_dir`` / ``depth_dir`` if given, else to the
    file's folder), and the files without a partner (one line each)."""
    if associations:
        assoc = Path(associations)
        if not assoc.is_file():
            raise RgbdError(f"{assoc}: no such association file")
        root = assoc.parent
        pairs = []
        for n, line in enumerate(assoc.read_text().splitlines(), 1):
            if not line.strip() or line.startswith("#"):
                continue
            parts = line.split()
            if len(parts) < 4:
                raise RgbdError(f"{assoc}:{n}: expected 'ts rgb_path ts depth_path' (TUM associate.py output)")
            rd = Path(rgb_dir) if rgb_dir else root
            dd = Path(depth_dir) if depth_dir else root
            pairs.append((Path(parts[3]).stem, rd / parts[1], dd / parts[3]))
        return pairs, []
    if not (rgb_dir and depth_dir):
        raise RgbdError("folder mode needs both --rgb-dir and --depth-dir (or --associations)")
    rd, dd = Path(rgb_dir), Path(depth_dir)
    for d in (rd, dd):
        if not d.is_dir():
            raise RgbdError(f"{d}: no such folder")
    rgbs = {p.stem: p for p in sorted(rd.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    depths = {p.stem: p for p in sorted(dd.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    common = sorted(set(rgbs) & set(depths))
    if not common:
        raise RgbdError(f"{rd} and {dd}: no files with the same name stem; pair them or pass --associations")
    unpaired = [f"{rgbs[s]} (no depth file {s}.*)" for s in sorted(set(rgbs) - set(depths))] + \
               [f"{depths[s]} (no colour file {s}.*)" for s in sorted(set(depths) - set(rgbs))]
    return [(s, rgbs[s], depths[s]) for s in common], unpaired


def prepare_out_dir(out_dir: Path) -> Path:
    """Folder mode's output folder, created and checked writable (one clear error otherwise)."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RgbdError(f"{out_dir}: cannot create the output folder ({e.strerror}); choose another --out-dir") from None
    if not os.access(out_dir, os.W_OK):
        raise RgbdError(f"{out_dir}: the output folder is not writable; choose another --out-dir")
    return out_dir


class FrameWorker:
    """A job, its Repairer (weights loaded once) and the output folder: :meth:`run` repairs one frame."""

    def __init__(self, job: FrameJob, out_dir: Path, rep: Repairer | None = None, debug: bool = False) -> None:
        self.job, self.out_dir, self.debug = job, Path(out_dir), debug
        self.rep = rep if rep is not None else build_repairer(job.repair)

    def run(self, stem: str, rgb_path: Path, depth_path: Path) -> tuple[str, str | None]:
        """Returns (stem, None) or (stem, the one-line reason it failed)."""
        try:
            repair_frame_files(self.job, self.rep, rgb_path, depth_path, *self.job.outputs(self.out_dir, stem))
        except RgbdError as e:
            return stem, str(e)
        except Exception as e:  # a frame that breaks anything else is reported and skipped too
            if self.debug:
                raise
            return stem, f"{type(e).__name__}: {e}"
        return stem, None


_PROCESS_WORKER: list[FrameWorker] = []  # set in each pool process by _init_process, never in the parent


def _init_process(job: dict, out_dir: str, threads: int, debug: bool) -> None:
    torch.set_num_threads(threads)
    _PROCESS_WORKER.append(FrameWorker(FrameJob.from_dict(job), Path(out_dir), debug=debug))


def _process_run(stem: str, rgb: Path, depth: Path) -> tuple[str, str | None]:
    return _PROCESS_WORKER[0].run(stem, rgb, depth)


@dataclass
class FolderSummary:
    total: int
    written: int
    seconds: float
    out_dir: Path
    failed: list[tuple[str, str]] = field(default_factory=list)

    @property
    def frames_per_second(self) -> float:
        return self.written / max(self.seconds, 1e-9)


def repair_folder(job: FrameJob, pairs: list[tuple[str, Path, Path]], out_dir: str | os.PathLike,
                  workers: int = 1, progress: bool = True, debug: bool = False) -> FolderSummary:
    """Run ``job`` on every pair into ``out_dir``; a frame that fails is reported on the bar and in the summary."""
    out_dir = prepare_out_dir(Path(out_dir))
    workers = max(1, workers)
    failures: list[tuple[str, str]] = []
    t0 = time.time()
    bar = tqdm(total=len(pairs), unit="frame", desc=job.command, disable=not progress)

    def done(stem: str, err: str | None) -> None:
        if err is not None:
            failures.append((stem, err))
            bar.write(f"skipped {stem}: {err}")
        bar.update(1)

    try:
        if workers == 1:
            worker = FrameWorker(job, out_dir, debug=debug)
            for pair in pairs:
                done(*worker.run(*pair))
        else:  # one process per worker, the cores shared between them
            threads = max(1, (os.cpu_count() or workers) // workers)
            with ProcessPoolExecutor(workers, mp.get_context("spawn"), _init_process,
                                     (job.as_dict(), str(out_dir), threads, debug)) as pool:
                for fut in as_completed([pool.submit(_process_run, *pair) for pair in pairs]):
                    done(*fut.result())
            failures.sort()
    finally:
        bar.close()
    return FolderSummary(total=len(pairs), written=len(pairs) - len(failures), seconds=time.time() - t0,
                         out_dir=out_dir, failed=failures)
