"""RGB-D file I/O with explicit depth units.

Inside the library depth is always ``float32`` metres with ``0`` meaning *missing*.
On disk it is whatever the camera or dataset wrote; a :class:`DepthFormat` names that
encoding, and :func:`read_depth` / :func:`write_depth` convert both ways. Integer formats
round-trip bit-exactly (read, then write, gives the same file values).

Format names (see :func:`get_format`):

==========================  ==============================================================
``uint16_mm``               16-bit PNG/PGM, millimetres (Kinect v1, RealSense D400, Xtion,
                            Azure Kinect, Redwood, 7-Scenes, SUN3D). 65535 reads as missing.
``uint16_tum_5000``         16-bit, metres = value / 5000 (TUM RGB-D).
``uint16_scale<N>``         16-bit, ``N`` units per metre, e.g. ``uint16_scale4000``
                            (RealSense L515, 0.25 mm), ``uint16_scale10000`` (Kinect v2
                            exports in 0.1 mm). Append ``_m65535`` to read 65535 as missing.
``uint8_nyu_10m``           8-bit NYU toolbox filled depth, metres = value * 10 / 255.
``middlebury_disp8_dmin<N>`` 8-bit Middlebury 2006 disparity (half size) with the scene's
                            dmin ``N``: depth mm = 3740 * 160 / (value + N); 0 = unknown.
``sunrgbd_png``             SUN RGB-D 16-bit PNG with the 3-bit rotation, millimetres.
``float_m``                 ``.npy`` or ``.pfm`` float metres; 0 = missing.
==========================  ==============================================================

Camera presets (``kinect_v1``, ``realsense_d400``, ``tum`` ...) map to these names; see
:data:`PRESETS`. 16-bit PGM files are accepted by every 16-bit format; their byte order
(big-endian as the PGM standard says, or little-endian as some tools write) is detected.

Colour: :func:`read_rgb` returns ``uint8`` HxWx3 in RGB order. An alpha channel is dropped,
a grayscale image is replicated to three channels, and 16-bit colour is scaled to 8 bits.

All writes are atomic: the bytes go to a temporary file in the target folder, which is then
renamed over the target, so an interrupted run never leaves a half-written file.
"""

from __future__ import annotations

import io as _io
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.cameras import CAMERAS, FORMAT_NAMES
from ..core.errors import RgbdError
from ..core.files import write_bytes_atomic
from .images import _decode_image, _encode_image, _parse_pfm, _read_bytes

MIDDLEBURY_FOCAL_BASELINE_MM = 3740.0 * 160.0


# A median valid depth outside this range almost always means the wrong scale.
PLAUSIBLE_RANGE_M = (0.01, 50.0)


@dataclass(frozen=True)
class DepthFormat:
    """How one depth encoding maps stored values to metres.

    ``kind`` is one of ``"scale"`` (metres = value / units_per_metre), ``"middlebury"``
    (disparity with ``dmin``), ``"sunrgbd"`` (bit-rotated millimetres) or ``"float"``.
    """

    name: str
    kind: str
    bits: int  # 8 or 16 for integer formats, 32 for float
    units_per_metre: float = 1.0
    missing_65535: bool = False
    dmin: int = 0

    def to_metres(self, raw: np.ndarray) -> np.ndarray:
        if self.kind == "float":
            return raw.astype(np.float32)
        v = raw.astype(np.float64)
        if self.kind == "scale":
            d = v / self.units_per_metre
            if self.missing_65535:
                d[raw == 65535] = 0.0
        elif self.kind == "middlebury":
            d = np.where(raw > 0, MIDDLEBURY_FOCAL_BASELINE_MM / (v + self.dmin) / 1000.0, 0.0)
        elif self.kind == "sunrgbd":
            r = raw.astype(np.uint32)
            mm = ((r >> 3) | (r << 13)) & 0xFFFF
            d = mm.astype(np.float64) / 1000.0
        else:  # pragma: no cover - construction guards this
            raise AssertionError(self.kind)
        return d.astype(np.float32)

    def from_metres(self, depth_m: np.ndarray) -> np.ndarray:
        d = np.asarray(depth_m, dtype=np.float64)
        valid = d > 0
        if self.kind == "float":
            return np.where(valid, d, 0.0).astype(np.float32)
        dtype = np.uint8 if self.bits == 8 else np.uint16
        top = np.iinfo(dtype).max
        if self.kind == "scale":
            v = np.rint(d * self.units_per_metre)
            # keep the sentinel free for "missing" when the format reserves it
            v = np.clip(v, 0, top - 1 if self.missing_65535 else top)
        elif self.kind == "middlebury":
            with np.errstate(divide="ignore"):
                v = np.rint(MIDDLEBURY_FOCAL_BASELINE_MM / np.where(valid, d * 1000.0, 1.0) - self.dmin)
            v = np.clip(v, 1, 255)
        elif self.kind == "sunrgbd":  # a 16-bit rotation: every millimetre value 0..65535 fits
            mm = np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint32)
            v = ((mm << 3) | (mm >> 13)) & 0xFFFF
        else:  # pragma: no cover
            raise AssertionError(self.kind)
        return np.where(valid, v, 0).astype(dtype)

    @property
    def range_m(self) -> tuple[float, float]:
        """The smallest and largest depth (metres) this format stores without changing it by
        more than half a step (a smaller value would round to 0 = missing, a larger one clip)."""
        if self.kind == "float":
            return (0.0, float(np.finfo(np.float32).max))
        if self.kind == "middlebury":  # disparity 1..255
            fb = MIDDLEBURY_FOCAL_BASELINE_MM / 1000.0
            return (fb / (255.5 + self.dmin), fb / (0.5 + self.dmin) if self.dmin > 0 else float("inf"))
        upm = 1000.0 if self.kind == "sunrgbd" else self.units_per_metre
        top = (2**self.bits - 1) - (1 if self.missing_65535 else 0)
        return (0.5 / upm, (top + 0.5) / upm)

    def check_range(self, depth_m: np.ndarray, path: object = "<array>", estimated: np.ndarray | None = None) -> np.ndarray:
        """Depth ready for :meth:`from_metres`: measured values outside :attr:`range_m` are
        refused with a message (never altered); ``estimated`` pixels (filled by the tool) are
        clipped into the range."""
        lo, hi = self.range_m
        d = np.asarray(depth_m, dtype=np.float64)
        out = (d > 0) & ((d < lo) | (d >= hi))
        if estimated is not None and out.any():
            est = np.asarray(estimated, bool) & out
            d = np.where(est, np.clip(d, lo, np.nextafter(hi, 0)), d)
            out &= ~est
        if out.any():
            bad = d[out]
            raise RgbdError(
                f"{path}: {int(out.sum())} depth values ({bad.min():.4g} .. {bad.max():.4g} m) do not fit "
                f"format {self.name}, which stores {lo:.4g} .. {hi:.4g} m; they would be changed on write. "
                "Choose a format that holds them with --out-format (float_m keeps any value)")
        return d

    @property
    def step_m(self) -> float:
        """The size of one stored step near 1 m, a bound on the quantisation error."""
        if self.kind == "scale":
            return 1.0 / self.units_per_metre
        if self.kind == "sunrgbd":
            return 1e-3
        if self.kind == "middlebury":
            return 1.0 / (MIDDLEBURY_FOCAL_BASELINE_MM / 1000.0)
        return 0.0


# Camera presets -> depth format names (rgbd_repair.core.cameras holds the table).
PRESETS: dict[str, str] = {name: cam.depth_format for name, cam in CAMERAS.items()}


_FIXED: dict[str, DepthFormat] = {
    "uint16_mm": DepthFormat("uint16_mm", "scale", 16, 1000.0, missing_65535=True),
    "uint16_tum_5000": DepthFormat("uint16_tum_5000", "scale", 16, 5000.0),
    "uint8_nyu_10m": DepthFormat("uint8_nyu_10m", "scale", 8, 25.5),
    "sunrgbd_png": DepthFormat("sunrgbd_png", "sunrgbd", 16),
    "float_m": DepthFormat("float_m", "float", 32),
}


_ALIASES = {"pfm": "float_m", "npy": "float_m", "pgm16_mm": "uint16_mm", "mm": "uint16_mm"}


_SCALE_RE = re.compile(r"^uint16_scale(\d+(?:\.\d+)?)(_m65535)?$")


_MIDDLEBURY_RE = re.compile(r"^middlebury_disp8_dmin(\d+)$")


def format_names() -> list[str]:
    """Every accepted name pattern and preset, for help texts and error messages."""
    return [*FORMAT_NAMES, *PRESETS]


def get_format(name: str | DepthFormat) -> DepthFormat:
    """Resolve a format name, a camera preset, or pass a :class:`DepthFormat` through."""
    if isinstance(name, DepthFormat):
        return name
    key = str(name).strip().lower()
    key = PRESETS.get(key, key)
    key = _ALIASES.get(key, key)
    if key in _FIXED:
        return _FIXED[key]
    m = _SCALE_RE.match(key)
    if m:
        upm = float(m.group(1))
        if upm <= 0:
            raise RgbdError(f"depth format {name!r}: units per metre must be positive")
        return DepthFormat(key, "scale", 16, upm, missing_65535=bool(m.group(2)))
    m = _MIDDLEBURY_RE.match(key)
    if m:
        return DepthFormat(key, "middlebury", 8, dmin=int(m.group(1)))
    raise RgbdError(
        f"unknown depth format {name!r}; use one of: {', '.join(format_names())}"
    )


def read_depth_raw(path: str | os.PathLike) -> np.ndarray:
    """The stored values of a depth file, unscaled (integers for PNG/PGM, float for PFM/NPY)."""
    path = Path(path)
    suffix = path.suffix.lower()
    data = _read_bytes(path)
    if suffix == ".npy":

        try:
            a = np.load(_io.BytesIO(data), allow_pickle=False)
        except Exception:
            raise RgbdError(f"{path}: not a readable .npy array (truncated?)") from None
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[:, :, 0]
        if a.ndim != 2:
            raise RgbdError(f"{path}: a depth .npy must be 2-D (H, W); this one has shape {a.shape}")
        return a
    if suffix == ".pfm" or data[:2] in (b"Pf", b"PF"):
        return _parse_pfm(data, path)
    img = _decode_image(data, path)
    if img.ndim == 3 and img.shape[2] == 4:  # an alpha channel carries no depth
        img = img[..., :3]
    if img.ndim == 3:
        if not all(np.array_equal(img[..., 0], img[..., c]) for c in range(1, img.shape[2])):
            raise RgbdError(
                f"{path}: has {img.shape[2]} different channels; a depth image has one "
                "(is this the colour image? swap --rgb and --depth)"
            )
        img = img[..., 0]
    return img


def _suggest_scale(raw: np.ndarray) -> str:
    v = raw[raw > 0].astype(np.float64)
    if v.size == 0:
        return ""
    med = float(np.median(v))
    cands = [("uint16_mm", 1000.0), ("uint16_tum_5000", 5000.0), ("uint16_scale10000", 10000.0),
             ("uint16_scale4000", 4000.0), ("float_m", 1.0), ("uint8_nyu_10m", 25.5)]
    # the scale that puts the typical depth nearest 2 m, a typical indoor distance
    name, upm = min(cands, key=lambda c: abs(np.log(med / c[1] / 2.0)))
    if 0.2 <= med / upm <= 15.0:
        return f"; the stored values (median {med:g}) fit --depth-format {name} ({med / upm:.2f} m)"
    return f"; the stored values have median {med:g}"


def validate_depth(depth_m: np.ndarray, path: str | os.PathLike = "<array>", fmt: DepthFormat | None = None,
                   raw: np.ndarray | None = None) -> None:
    """Raise :class:`RgbdError` for depth that cannot be right: NaN/inf/negative, no valid
    pixel, or a typical valid depth outside 1 cm .. 50 m (the wrong scale)."""
    if not np.all(np.isfinite(depth_m)):
        n = int(np.size(depth_m) - np.isfinite(depth_m).sum())
        raise RgbdError(f"{path}: {n} NaN or infinite depth values; mark missing pixels with 0 instead")
    if np.any(depth_m < 0):
        n = int((depth_m < 0).sum())
        raise RgbdError(f"{path}: {n} negative depth values; depth must be >= 0 with 0 = missing")
    valid = depth_m > 0
    if not valid.any():
        raise RgbdError(f"{path}: no valid depth pixel (all are 0 = missing); check the file and --depth-format")
    med = float(np.median(depth_m[valid]))
    lo, hi = PLAUSIBLE_RANGE_M
    if not lo <= med <= hi:
        hint = _suggest_scale(raw) if raw is not None else ""
        name = fmt.name if fmt is not None else "the given format"
        raise RgbdError(
            f"{path}: typical depth {med:.4g} m under {name} is implausible (expected {lo}..{hi} m); "
            f"likely the wrong scale{hint}"
        )


def read_depth(path: str | os.PathLike, fmt: str | DepthFormat, validate: bool = True) -> np.ndarray:
    """Read a depth file as float32 metres (HxW, 0 = missing).

    Raises :class:`RgbdError` naming the file, the problem and the fix when the file is
    missing, unreadable, of a bit depth the format does not use, or implausible after scaling.
    """
    f = get_format(fmt)
    path = Path(path)
    raw = read_depth_raw(path)
    if f.kind == "float":
        if raw.dtype.kind != "f":
            raise RgbdError(
                f"{path}: holds {raw.dtype} integers but format float_m expects float metres (.npy/.pfm); "
                "use an integer format such as uint16_mm"
            )
    else:
        if raw.dtype.kind == "f":
            raise RgbdError(f"{path}: holds float values but format {f.name} is integer; use --depth-format float_m")
        want = np.uint8 if f.bits == 8 else np.uint16
        if raw.dtype != want:
            bits = raw.dtype.itemsize * 8
            if f.bits == 16 and bits == 8:
                fix = ("8-bit depth is usually NYU's filled depth (--depth-format uint8_nyu_10m) or a Middlebury "
                       "disparity (--depth-format middlebury_disp8_dmin<N>)")
            else:
                fix = ("16-bit depth is usually millimetres (--depth-format uint16_mm) or TUM's value/5000 "
                       "(--depth-format uint16_tum_5000)")
            raise RgbdError(f"{path}: holds {bits}-bit values but format {f.name} expects {f.bits}-bit; {fix}")
    depth = f.to_metres(raw)
    if validate:
        validate_depth(depth, path, f, raw)
    return depth


def write_depth(path: str | os.PathLike, depth_m: np.ndarray, fmt: str | DepthFormat,
                estimated: np.ndarray | None = None) -> None:
    """Write float metres (0 = missing) in ``fmt``, atomically. The file type follows the
    extension: .png/.pgm for integer formats, .npy/.pfm for ``float_m``. A value the format
    cannot hold is refused (:meth:`DepthFormat.check_range`) unless it is marked in
    ``estimated`` (pixels the tool filled), which is clipped into the format's range."""
    f = get_format(fmt)
    path = Path(path)
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise RgbdError(f"{path}: depth to write must be 2-D (H, W), got shape {depth_m.shape}")
    if not np.all(np.isfinite(depth_m)):
        raise RgbdError(f"{path}: refusing to write NaN or infinite depth; mark missing pixels with 0")
    enc = f.from_metres(f.check_range(depth_m, path, estimated))
    suffix = path.suffix.lower()
    if f.kind == "float":
        if suffix == ".npy":

            b = _io.BytesIO()
            np.save(b, enc.astype(np.float32))
            data = b.getvalue()
        elif suffix == ".pfm":
            h, w = enc.shape
            data = f"Pf\n{w} {h}\n-1.0\n".encode() + enc[::-1].astype("<f4").tobytes()
        else:
            raise RgbdError(f"{path}: format float_m is written as .npy or .pfm; change the extension")
    else:
        if suffix not in (".png", ".pgm", ".tif", ".tiff"):
            raise RgbdError(f"{path}: integer depth format {f.name} is written as .png or .pgm; change the extension")
        data = _encode_image(path, enc)
    write_bytes_atomic(path, data)
