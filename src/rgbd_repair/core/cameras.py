"""Camera presets: one name sets the depth format and, where a nominal calibration is known,
the intrinsics (``--camera NAME`` on every command; ``rgbd-repair formats`` lists them).

Pure Python with no imports beyond the standard library, so that ``rgbd-repair formats`` and
``--help`` start at once. :data:`rgbd_repair.io.PRESETS` (depth formats) and
:data:`rgbd_repair.core.geometry.INTRINSICS_PRESETS` are derived from this table.

Intrinsics are nominal values for a 640x480 (or the sensor's native) depth image; a
calibrated unit differs by a few pixels, so give the unit's own calibration (``--intrinsics``)
where it matters. Where no single nominal calibration exists (Azure Kinect modes, SUN RGB-D's
four sensors, RealSense L515 resolutions), the preset sets the depth format only.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import RgbdError

# The fixed depth format names of rgbd_repair.io, plus the two patterns (kept in step by a test).
FORMAT_NAMES = ("uint16_mm", "uint16_tum_5000", "uint8_nyu_10m", "sunrgbd_png", "float_m",
                "uint16_scale<N>[_m65535]", "middlebury_disp8_dmin<N>")


@dataclass(frozen=True)
class Camera:
    name: str
    depth_format: str
    intrinsics: tuple[float, float, float, float, int, int] | None  # fx, fy, cx, cy, width, height
    note: str
    # how the sensor measures: structured_light, stereo (active IR stereo), tof, or "" (mixed/unknown);
    # the error head's bound is calibrated per kind (Repairer(camera_kind=...))
    kind: str = ""


_VGA_525 = (525.0, 525.0, 319.5, 239.5, 640, 480)


_XTION = (570.342, 570.342, 320.0, 240.0, 640, 480)


_TUM = (517.3, 516.5, 318.6, 255.3, 640, 480)


_D400 = (615.0, 615.0, 320.0, 240.0, 640, 480)


CAMERAS: dict[str, Camera] = {c.name: c for c in (
    Camera("kinect_v1", "uint16_mm", _VGA_525, "Microsoft Kinect v1 (OpenNI export), 640x480", "structured_light"),
    Camera("kinect_v2", "uint16_scale10000_m65535", None,
           "Kinect v2 exports in 0.1 mm, 65535 = missing; intrinsics: the unit's own (libfreenect2 / SDK)", "tof"),
    Camera("azure_kinect", "uint16_mm", None, "Azure Kinect, millimetres; intrinsics depend on the depth mode", "tof"),
    Camera("realsense_d400", "uint16_mm", _D400, "Intel RealSense D400 series at 640x480, z16 millimetres", "stereo"),
    Camera("realsense_d435", "uint16_mm", _D400, "Intel RealSense D435 at 640x480", "stereo"),
    Camera("realsense_l515", "uint16_scale4000", None, "Intel RealSense L515, 0.25 mm units", "tof"),
    Camera("xtion", "uint16_mm", _XTION, "ASUS Xtion (OpenNI), 640x480", "structured_light"),
    Camera("primesense", "uint16_mm", _VGA_525, "PrimeSense Carmine / OpenNI, 640x480", "structured_light"),
    Camera("redwood", "uint16_mm", _VGA_525, "Redwood datasets (PrimeSense)", "structured_light"),
    Camera("7scenes", "uint16_mm", (585.0, 585.0, 320.0, 240.0, 640, 480), "Microsoft 7-Scenes (Kinect v1)", "structured_light"),
    Camera("sun3d", "uint16_mm", _XTION, "SUN3D (Xtion)", "structured_light"),
    Camera("tum", "uint16_tum_5000", _TUM, "TUM RGB-D (value / 5000 = metres), freiburg1 calibration", "structured_light"),
    Camera("tum_fr1", "uint16_tum_5000", _TUM, "TUM RGB-D freiburg1", "structured_light"),
    Camera("nyu", "uint8_nyu_10m", (518.8579, 519.4696, 325.5824, 253.7362, 640, 480),
           "NYU Depth v2 toolbox filled depth (8-bit, 10 m), colour camera calibration", "structured_light"),
    Camera("sunrgbd", "sunrgbd_png", None, "SUN RGB-D (bit-rotated millimetres); intrinsics ship with each frame"),
)}


def get_camera(name: str) -> Camera:
    """A camera preset by name; an unknown name lists the known ones."""
    key = str(name).strip().lower()
    if key not in CAMERAS:

        raise RgbdError(f"unknown camera {name!r}; one of {', '.join(CAMERAS)} (see 'rgbd-repair formats')")
    return CAMERAS[key]
