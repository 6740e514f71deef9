"""Atomic file writes: a temporary file beside the target, fsynced, then renamed over it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

from .errors import RgbdError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _output_folder(path: Path) -> Path:
    """``path``'s folder, which must exist as a folder; else one clear error."""
    folder = path.parent
    if folder.exists() and not folder.is_dir():
        raise RgbdError(f"{path}: {folder} is a file, not a folder; choose another output path")
    if not folder.is_dir():
        raise RgbdError(f"{path}: the output folder {folder} does not exist; create it first")
    return folder


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    folder = _output_folder(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise RgbdError(f"{path}: cannot write in {folder} ({e.strerror}); choose a writable folder") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; an ordinary write respects the umask
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_all(writes: list[tuple[Path, Callable[[Path], None]]]) -> None:
    """Run every write; if one fails, remove the ones already written for this frame."""
    done: list[Path] = []
    try:
        for path, fn in writes:
            fn(path)
            done.append(path)
    except BaseException:
        for p in done:
            try:
                p.unlink()
            except OSError:
                pass
        raise


def check_writable(path: str | os.PathLike, suffixes: tuple[str, ...] | None = None, what: str = "output") -> Path:
    """Before any work: ``path``'s folder exists and is writable, and its extension is one of
    ``suffixes`` (lower case, with the dot) where given; else one clear error."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise RgbdError(f"{path}: the {what} is written as {' or '.join(suffixes)}; change the extension")
    folder = _output_folder(path)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise RgbdError(f"{path}: the output folder {folder} is not writable; choose a writable folder")
    if path.is_dir():
        raise RgbdError(f"{path}: is a folder; give a file name")
    return path
