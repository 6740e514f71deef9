"""Temporal repair of a sequence (``rgbd-repair repair --input ... --temporal``): each frame's fills
are smoothed toward the previous output, re-projected into the frame with the camera poses (the
sequence's own, or Open3D's RGB-D odometry frame to frame where it has none).

The rule is librealsense's temporal filter (an exponential moving average with a threshold),
moved into 3-D and applied to filled pixels only: frame t is repaired on its own; the previous
output is forward-warped into t (:func:`rgbd_repair.geometry.reproject_depth`, a z-buffer); at a
pixel missing in t's input, where the warped value exists, is not within ``edge_px`` of a depth
discontinuity of the warped map (a small pose or time-stamp error puts either side's depth on
the other), agrees with t's own measurements around it (the warp is confirmed there) and agrees
with t's fill within ``delta`` (relative), the output is
``alpha * fill + (1 - alpha) * warped``. Elsewhere the fill stands: new evidence wins over the
history. Measured pixels of t are never changed.

Measured first and kept (SPEC "Temporal"): giving the warped previous output to the network as
if measured made the hidden-pixel RMSE worse (a warped value is less accurate near the holes than
the network's own fill from the frame's context), so the history only smooths.

Where a frame has no pose and odometry is off, or odometry does not converge, the frame is
repaired on its own and the history starts again from it (``stats["restarts"]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import RgbdError
from .geometry import Intrinsics, reproject_depth

__all__ = ["TemporalRepairer"]


@dataclass
class _State:
    depth: np.ndarray        # the previous output, metres
    intrinsics: Intrinsics   # the output's
    pose: np.ndarray | None  # the pose the history is warped with (refined, when refine_pose)
    given: np.ndarray | None  # the frame's own pose, as given
    rgb: np.ndarray          # the raw frame (at the depth's size), for odometry
    raw: np.ndarray


def _upsample2(a: np.ndarray, h: int, w: int, nearest: bool = False) -> np.ndarray:
    """Every-2nd-pixel samples (``a[i, j]`` at pixel (2i, 2j)) to an h x w image: linearly between
    neighbouring samples, or the nearest one (OpenCV's warpAffine; the last row and column repeated)."""
    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    return cv2.warpAffine(a, np.float32([[0.5, 0, 0], [0, 0.5, 0]]), (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)


class TemporalRepairer:
    """Wraps a :class:`rgbd_repair.repairer.Repairer` for a sequence; call :meth:`repair` on its
    frames in order. ``alpha``: the weight of the new fill (1: no smoothing); ``delta``: the
    relative disagreement above which the new fill stands alone; ``edge_px``: the half-width of
    the window in which a warped depth discontinuity (more than ``delta`` relative) disqualifies
    the history. ``check_px``, ``check_rel``: the history is used only where, over the pixels
    measured in this frame within ``check_px`` (a (2 check_px + 1)-pixel square), it agrees with
    the measurement within ``check_rel`` (relative mean): the frame's own measurements confirm
    the warp there (where that square holds fewer than 6 such pixels, the frame's median stands
    in). ``odometry``: None tracks with Open3D's RGB-D odometry only where a frame has
    no pose, True always, False never (a frame without a pose then starts a new history).
    ``warp_step``: 1 warps every pixel; 2 warps frames of at least 240 x 240 on every 2nd pixel, at
    half the cost and less consistent near depth edges (docs/RECORDINGS.md, "Cost").
    ``refine_pose``: the motion between two frames with given poses is refined by that odometry,
    started at it (external poses, e.g. motion capture, are registered to the depth only to a
    centimetre or so; where the odometry does not converge the given motion stands,
    ``stats["refine_failed"]``)."""

    def __init__(self, repairer, alpha: float = 0.2, delta: float = 0.5, edge_px: int = 3, check_px: int = 7,
                 check_rel: float = 0.02, odometry: bool | None = None, refine_pose: bool = False,
                 warp_step: int = 1, max_depth: float = 10.0) -> None:
        if not 0.0 < alpha <= 1.0:
            raise RgbdError(f"alpha (the new fill's weight) must be in (0, 1], got {alpha}")
        if delta <= 0:
            raise RgbdError(f"delta (relative agreement) must be positive, got {delta}")
        self.repairer = repairer
        self.alpha, self.delta, self.edge_px = float(alpha), float(delta), int(edge_px)
        self.check_px, self.check_rel = int(check_px), float(check_rel)
        self.odometry, self.refine_pose = odometry, bool(refine_pose)
        if warp_step not in (1, 2):
            raise RgbdError(f"warp_step is 1 (every pixel) or 2 (every 2nd pixel), got {warp_step}")
        self.warp_step = int(warp_step)
        self.max_depth = float(max_depth)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next frame is repaired on its own."""
        self._state: _State | None = None
        self.stats = {"frames": 0, "smoothed_px": 0, "filled_px": 0, "restarts": 0, "odometry_lost": 0,
                      "refine_failed": 0}

    def _pose(self, rgb, depth, intrinsics, pose):
        """This frame's camera-to-world pose (its own, tracked or refined by odometry, or None)."""
        st = self._state
        track = self.odometry if self.odometry is not None else pose is None
        refine = not track and self.refine_pose and pose is not None and st is not None and st.given is not None
        if not (track or refine):
            return pose
        if st is None or st.pose is None:
            return pose if pose is not None else np.eye(4)
        from .fusion import rgbd_odometry

        given = np.linalg.inv(st.given) @ pose if refine else None  # the motion the given poses say
        T = rgbd_odometry(rgb, depth, st.rgb, st.raw, intrinsics, self.max_depth, init=given)
        if T is None:
            self.stats["refine_failed" if refine else "odometry_lost"] += 1
            return st.pose @ given if refine else None
        return st.pose @ T

    def warped_history(self, depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray) -> np.ndarray:
        """The previous output in this frame's camera (metres) beside this frame's ``depth`` (its
        input at the output's size, 0 = missing): 0 where none landed, near a warped depth
        discontinuity, or where this frame's measurements around disagree with it. With
        ``warp_step`` 2, frames of at least 240 rows and columns are warped and checked on every
        2nd pixel (the windows' half-widths halved, rounded down) and interpolated linearly back
        between valid samples: a quarter of the work."""
        st = self._state
        h, w = depth.shape
        s = self.warp_step if min(h, w) >= 240 else 1
        src, k_src, d, k_dst = st.depth, st.intrinsics, depth, intrinsics
        if s > 1:  # every s-th pixel from the first: the corner grid's intrinsics
            src, k_src = st.depth[::s, ::s], st.intrinsics.scaled(1.0 / s, "corner")
            d, k_dst = depth[::s, ::s], intrinsics.scaled(1.0 / s, "corner")
        warped = reproject_depth(src, k_src, st.pose, k_dst, pose, d.shape)
        have = warped > 0
        edge_px, check_px = (px if px <= 0 else max(1, px // s) for px in (self.edge_px, self.check_px))
        if edge_px > 0 and have.any():
            k = np.ones((2 * edge_px + 1,) * 2, np.uint8)
            lo = cv2.erode(np.where(have, warped, np.float32(1e9)), k)
            hi = cv2.dilate(warped, k)
            have &= hi <= lo * np.float32(1.0 + self.delta)
        both = have & (d > 0)
        if check_px > 0 and both.any():
            rel = np.abs(warped - d)
            rel /= np.maximum(d, np.float32(1e-3))
            rel[~both] = 0.0
            win = (2 * check_px + 1,) * 2
            num = cv2.boxFilter(rel, -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
            den = cv2.boxFilter(both.astype(np.float32), -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
            sub = rel[::4, ::4][both[::4, ::4]]  # the frame's typical disagreement, where too few pixels agree locally
            typical = float(np.median(sub if sub.size >= 100 else rel[both]))
            local = np.where(den > 5, num / np.maximum(den, np.float32(1.0)), np.float32(typical))
            have &= local <= self.check_rel
        prior = np.where(have, warped, np.float32(0.0))
        if s > 1:  # linear between samples, on the pixels whose nearest sample is valid (an invalid
            # neighbour stands in with the largest valid sample beside it: no zeros mixed in)
            prior = _upsample2(np.where(have, prior, cv2.dilate(prior, np.ones((3, 3), np.uint8))), h, w)
            prior *= _upsample2(have.view(np.uint8), h, w, nearest=True)
        return prior

    def repair(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray | None = None,
               keep_measured: bool = True, scale: int = 1, grid: str = "center"):
        """Repair one frame of the sequence (depth metres, 0 = missing; colour at its size or
        ``scale`` times larger; ``intrinsics`` of the depth; ``pose`` 4x4 camera-to-world or None).
        Returns the repairer's :class:`RepairResult` (``scale`` > 1: super-resolved on ``grid``,
        the history kept at the output's resolution) with the smoothed fills and
        ``timings_ms["temporal"]``."""
        import time

        if intrinsics is None:
            raise RgbdError("temporal repair needs the camera intrinsics: give --camera NAME (or a recording with them)")
        depth = np.asarray(depth, np.float32)
        res = self.repairer.repair(rgb, depth, scale=scale, keep_measured=keep_measured, grid=grid)
        t0 = time.perf_counter()
        rgb_lr = rgb if rgb.shape[:2] == depth.shape else cv2.resize(rgb, depth.shape[::-1], interpolation=cv2.INTER_AREA)
        given, pose = pose, self._pose(rgb_lr, depth, intrinsics, pose)
        out_intr = intrinsics if scale == 1 else intrinsics.scaled(scale, grid)
        st = self._state
        if st is not None and pose is not None and st.pose is not None and st.depth.shape == res.depth.shape:
            lr = depth if scale == 1 else cv2.resize(depth, res.depth.shape[::-1], interpolation=cv2.INTER_NEAREST)
            prior = self.warped_history(lr, out_intr, pose)
            fill = res.depth
            use = res.filled & (prior > 0) & (np.abs(fill - prior) <= self.delta * fill)
            res.depth = np.where(use, self.alpha * fill + (1.0 - self.alpha) * prior, fill).astype(np.float32)
            self.stats["smoothed_px"] += int(use.sum())
        elif st is not None:
            self.stats["restarts"] += 1
        self.stats["filled_px"] += int(res.filled.sum())
        self.stats["frames"] += 1
        self._state = _State(res.depth.copy(), out_intr, pose, given, rgb_lr, depth)
        res.timings_ms["temporal"] = 1e3 * (time.perf_counter() - t0)
        return res
