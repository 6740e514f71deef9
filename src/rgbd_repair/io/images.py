"""Image codecs (OpenCV, with PGM and PFM parsed here) and colour images."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import RgbdError
from ..core.files import write_bytes_atomic


def _read_bytes(path: Path) -> bytes:
    if not path.exists():
        raise RgbdError(f"{path}: no such file; check the path")
    if path.is_dir():
        raise RgbdError(f"{path}: is a folder, not an image file; give a file (or use the --*-dir options)")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RgbdError(f"{path}: cannot be read ({e.strerror}); check its permissions") from None
    if not data:
        raise RgbdError(f"{path}: the file is empty; re-export it from the camera")
    return data


def _parse_pgm(data: bytes, path: Path) -> np.ndarray:
    """Binary PGM (P5). 16-bit samples: byte order detected (standard is big-endian)."""
    tokens: list[bytes] = []
    i = 2
    while len(tokens) < 3:
        while i < len(data) and data[i : i + 1].isspace():
            i += 1
        if i < len(data) and data[i : i + 1] == b"#":
            while i < len(data) and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < len(data) and not data[j : j + 1].isspace():
            j += 1
        if j == i:
            raise RgbdError(f"{path}: truncated PGM header; the file is damaged")
        tokens.append(data[i:j])
        i = j
    i += 1  # the single whitespace after maxval
    try:
        w, h, maxval = (int(t) for t in tokens)
    except ValueError:
        raise RgbdError(f"{path}: malformed PGM header; the file is damaged") from None
    nbytes = 2 if maxval > 255 else 1
    need = w * h * nbytes
    if len(data) - i < need:
        raise RgbdError(f"{path}: truncated PGM (expected {need} bytes of pixels, found {len(data) - i})")
    buf = data[i : i + need]
    if nbytes == 1:
        return np.frombuffer(buf, np.uint8).reshape(h, w).copy()
    big = np.frombuffer(buf, ">u2").reshape(h, w).astype(np.uint16)
    little = np.frombuffer(buf, "<u2").reshape(h, w).astype(np.uint16)
    # Depth in sensor units is small and smooth: the wrong byte order scatters the values
    # over the whole 16-bit range. Pick the order with the smaller typical valid value.
    def typical(a: np.ndarray) -> float:
        v = a[(a > 0) & (a < 65535)]
        return float(np.median(v)) if v.size else 0.0

    return little if typical(little) < typical(big) else big


def _parse_pfm(data: bytes, path: Path) -> np.ndarray:
    try:
        header, rest = data.split(b"\n", 1)
        dims, rest = rest.split(b"\n", 1)
        scale_line, rest = rest.split(b"\n", 1)
        channels = {b"Pf": 1, b"PF": 3}[header.strip()]
        w, h = (int(t) for t in dims.split())
        scale = float(scale_line)
    except (ValueError, KeyError):
        raise RgbdError(f"{path}: not a valid PFM file (bad header)") from None
    dt = "<f4" if scale < 0 else ">f4"
    need = w * h * channels * 4
    if len(rest) < need:
        raise RgbdError(f"{path}: truncated PFM (expected {need} bytes of pixels, found {len(rest)})")
    a = np.frombuffer(rest[:need], dt).reshape(h, w, channels)[::-1, :, 0]
    return a.astype(np.float32)


@contextlib.contextmanager
def _quiet_stderr():
    """Silence what the C decoders print on fd 2 (``libpng error: ...``): a damaged file gets
    our one-line message instead."""
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _decode_image(data: bytes, path: Path) -> np.ndarray:
    if data[:2] == b"P5":
        return _parse_pgm(data, path)
    with _quiet_stderr():
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RgbdError(f"{path}: not a readable image (truncated or not PNG/JPEG/PGM); re-export the file")
    return img


def _encode_image(path: Path, img: np.ndarray) -> bytes:
    suffix = path.suffix.lower()
    if suffix == ".pgm":
        h, w = img.shape[:2]
        maxval = 65535 if img.dtype == np.uint16 else 255
        body = img.astype(">u2").tobytes() if img.dtype == np.uint16 else img.tobytes()
        return f"P5\n{w} {h}\n{maxval}\n".encode() + body
    if suffix not in (".png", ".tif", ".tiff") and img.dtype == np.uint16:
        raise RgbdError(f"{path}: 16-bit depth needs a .png, .pgm or .tiff file name")
    ok, buf = cv2.imencode(suffix or ".png", img)
    if not ok:
        raise RgbdError(f"{path}: OpenCV cannot encode {suffix!r} files; use .png")
    return buf.tobytes()


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image as uint8 HxWx3 RGB. Alpha is dropped, grayscale replicated,
    16-bit colour scaled to 8 bits."""
    path = Path(path)
    img = _decode_image(_read_bytes(path), path)
    if img.dtype == np.uint16 and (img.ndim == 2 or img.shape[2] == 1):
        raise RgbdError(f"{path}: is a 16-bit single-channel image, which is depth, not colour; "
                        "give the colour image as --rgb (swap --rgb and --depth?)")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise RgbdError(f"{path}: colour image has unsupported sample type {img.dtype}; save it as 8-bit PNG or JPEG")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[:, :, :3]
    elif img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[:, :, ::-1])


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write uint8 HxWx3 RGB atomically (PNG or JPEG by extension)."""
    path = Path(path)
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise RgbdError(f"{path}: colour to write must be uint8 HxWx3, got {rgb.dtype} {rgb.shape}")
    write_bytes_atomic(path, _encode_image(path, np.ascontiguousarray(rgb[:, :, ::-1])))


def check_pair(rgb: np.ndarray, depth: np.ndarray, rgb_path: object = "rgb", depth_path: object = "depth") -> None:
    """Raise when colour and depth do not have the same height and width."""
    if rgb.shape[:2] != depth.shape[:2]:
        raise RgbdError(
            f"{depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but colour {rgb_path} is "
            f"{rgb.shape[1]}x{rgb.shape[0]}; register/resize them to the same size "
            "(for super-resolution use the upsample command with --scale)"
        )
