"""TUM RGB-D and 7-Scenes folders with their poses."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

import numpy as np

from ...core.cameras import get_camera
from ...core.errors import RgbdError
from ...core.geometry import INTRINSICS_PRESETS, Intrinsics, load_intrinsics
from ...io.depth import read_depth
from ...io.images import read_rgb
from .frame import RecordedFrame, RecordingState, _fit_intrinsics
from .poses import POSE_MAX_DT, nearest_pose, read_trajectory


def _folder_defaults(rec: RecordingState, kind: str) -> tuple[str, Intrinsics]:
    """Depth format and intrinsics of a folder: --depth-format / intrinsics given, else --camera's,
    else camera.json (written by ``repair`` into its output folders), else the dataset's own."""

    preset = "tum" if kind == "tum" else "7scenes"
    json_fmt, json_intr = None, None
    cam_json = rec.path / "camera.json"
    if cam_json.is_file():

        try:
            obj = json.loads(cam_json.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RgbdError(f"{cam_json}: not a readable JSON file ({e}); remove it or fix it") from None
        json_fmt = obj.get("depth_format")
        if "fx" in obj or "intrinsic_matrix" in obj:
            json_intr = load_intrinsics(cam_json)
    cam = get_camera(rec.camera) if rec.camera else None
    fmt = rec.depth_format or (cam.depth_format if cam else None) or json_fmt or get_camera(preset).depth_format
    intr = rec.intrinsics or (INTRINSICS_PRESETS.get(cam.name) if cam else None) or json_intr or INTRINSICS_PRESETS[preset]
    return fmt, intr


def _tum_pairs(root: Path) -> list[tuple[float, Path, Path]]:
    """(depth timestamp, rgb, depth) of a TUM folder."""
    for name in ("associations.txt", "associate.txt", "assoc.txt", "associations_rgbd.txt"):
        assoc = root / name
        if assoc.is_file():
            pairs = []
            for n, line in enumerate(assoc.read_text().splitlines(), 1):
                if not line.strip() or line.startswith("#"):
                    continue
                v = line.split()
                if len(v) < 4:
                    raise RgbdError(f"{assoc}:{n}: expected 'ts rgb_path ts depth_path' (TUM associate.py output)")
                a, b = (v[0], v[1], v[2], v[3]), None
                # associate.py writes rgb first; some tools write depth first: tell by the folder name
                if "depth" in v[1] and "rgb" in v[3]:
                    a = (v[2], v[3], v[0], v[1])
                pairs.append((float(a[2]), root / a[1], root / a[3]))
            return pairs
    if (root / "rgb.txt").is_file() and (root / "depth.txt").is_file():
        def lst(p):
            out = []
            for line in p.read_text().splitlines():
                if line.strip() and not line.startswith("#"):
                    t, f = line.split()[:2]
                    out.append((float(t), root / f))
            return out
        rgbs, depths = lst(root / "rgb.txt"), lst(root / "depth.txt")
        rt = np.array([t for t, _ in rgbs])
        pairs = []
        for t, d in depths:
            j = int(np.argmin(np.abs(rt - t)))
            if abs(rt[j] - t) < POSE_MAX_DT:
                pairs.append((t, rgbs[j][1], d))
        return pairs
    rgb_dir, depth_dir = root / "rgb", root / "depth"
    if rgb_dir.is_dir() and depth_dir.is_dir():
        rgbs = {p.stem: p for p in rgb_dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")}
        pairs = []
        for d in sorted(depth_dir.iterdir()):
            if d.stem in rgbs and d.suffix.lower() in (".png", ".pgm", ".npy", ".pfm"):
                try:
                    t = float(d.stem)
                except ValueError:
                    t = float(len(pairs))
                pairs.append((t, rgbs[d.stem], d))
        pairs.sort(key=lambda p: p[0])
        return pairs
    raise RgbdError(f"{root}: a TUM folder needs associations.txt, rgb.txt + depth.txt, or rgb/ and depth/ "
                    "with the same file names")


def _7scenes_items(root: Path) -> list[tuple[str, Path, Path, Path | None]]:
    items = []
    if (root / "depth").is_dir():
        for d in sorted((root / "depth").glob("frame-*.png")):
            stem = d.stem.replace(".depth", "")
            rgb = next((p for p in ((root / "rgb") / f"{stem}{e}" for e in (".color.png", ".png", ".jpg", ".color.jpg"))
                        if p.is_file()), None)
            pose = next((p for p in ((root / "pose") / f"{stem}{e}" for e in (".pose.txt", ".txt")) if p.is_file()), None)
            if rgb is not None:
                items.append((stem, rgb, d, pose))
    else:
        for d in sorted(root.glob("frame-*.depth.png")):
            stem = d.name[: -len(".depth.png")]
            rgb = root / f"{stem}.color.png"
            pose = root / f"{stem}.pose.txt"
            if rgb.is_file():
                items.append((stem, rgb, d, pose if pose.is_file() else None))
    if not items:
        raise RgbdError(f"{root}: no 7-Scenes frames (frame-N.color.png + frame-N.depth.png, or rgb/ depth/ pose/)")
    return items


def _read_pose_matrix(path: Path) -> np.ndarray:
    try:
        T = np.loadtxt(path, dtype=np.float64)
    except Exception:  # noqa: BLE001
        raise RgbdError(f"{path}: not a 4x4 pose matrix (16 numbers)") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise RgbdError(f"{path}: not a 4x4 pose matrix (16 numbers), got shape {T.shape}")
    return T


def _folder_frames(rec: RecordingState) -> Iterator[RecordedFrame]:
    fmt, intr = _folder_defaults(rec, rec.kind)
    rec.depth_encoding = fmt
    if rec.kind == "tum":
        pairs = _tum_pairs(rec.path)
        traj = None
        for name in ("groundtruth.txt", "trajectory.txt"):
            if (rec.path / name).is_file():
                traj = read_trajectory(rec.path / name)
                break
        items = [(f"{t:.6f}" if d.stem.replace(".", "").isdigit() else d.stem, t, r, d,
                  None if traj is None else nearest_pose(*traj, t)) for t, r, d in pairs]
    else:
        items = [(stem, float(i), r, d, _read_pose_matrix(p) if p else None)
                 for i, (stem, r, d, p) in enumerate(_7scenes_items(rec.path))]
    if not items:
        raise RgbdError(f"{rec.path}: no frames found")
    for i, (name, t, r, d, pose) in enumerate(items):
        depth = read_depth(d, fmt)
        rgb = read_rgb(r)
        yield RecordedFrame(rgb, depth, t, _fit_intrinsics(intr, depth.shape, d), pose, i, d.stem,
                            {"rgb_path": r, "depth_path": d})


def folder_frame_count(rec: RecordingState) -> int:
    """The frames of a TUM or 7-Scenes folder, without reading them."""
    return len(_tum_pairs(rec.path)) if rec.kind == "tum" else len(_7scenes_items(rec.path))
