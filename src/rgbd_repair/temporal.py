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

from concurrent.futures import ThreadPoolExecutor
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


class TemporalRepairer:
    """Wraps a :class:`rgbd_repair.repairer.Repairer` for a sequence; call :meth:`repair` on its
    frames in order. ``alpha``: the weight of the new fill (1: no smoothing); ``delta``: the
    relative disagreement above which the new fill stands alone; ``edge_px``: the half-width of
    the window in which a warped depth discontinuity (more than ``delta`` relative) disqualifies
    the history. ``check_px``, ``check_rel``: the history is used only where, over the pixels
    measured in this frame within ``check_px`` (a (2 check_px + 1)-pixel square), it agrees with
    the measurement within ``check_rel`` (relative mean): the frame's own measurements confirm
    the warp there (where that square holds fewer than 6 such pixels, the frame's median stands
    in; on frames of at least 240 x 240 the check runs on every 2nd pixel, :meth:`warped_history`).
    ``odometry``: None tracks with Open3D's RGB-D odometry only where a frame has no pose, True
    always, False never (a frame without a pose then starts a new history).
    ``refine_pose``: the motion between two frames with given poses is refined by that odometry,
    started at it (external poses, e.g. motion capture, are registered to the depth only to a
    centimetre or so; where the odometry does not converge the given motion stands,
    ``stats["refine_failed"]``)."""

    def __init__(self, repairer, alpha: float = 0.2, delta: float = 0.5, edge_px: int = 3, check_px: int = 7,
                 check_rel: float = 0.02, odometry: bool | None = None, refine_pose: bool = False,
                 max_depth: float = 10.0) -> None:
        if not 0.0 < alpha <= 1.0:
            raise RgbdError(f"alpha (the new fill's weight) must be in (0, 1], got {alpha}")
        if delta <= 0:
            raise RgbdError(f"delta (relative agreement) must be positive, got {delta}")
        self.repairer = repairer
        self.alpha, self.delta, self.edge_px = float(alpha), float(delta), int(edge_px)
        self.check_px, self.check_rel = int(check_px), float(check_rel)
        self.odometry, self.refine_pose = odometry, bool(refine_pose)
        self.max_depth = float(max_depth)
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="rgbd-repair-temporal")  # see repair()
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
        discontinuity, or where this frame's measurements around disagree with it. The warp and
        the discontinuity check run at full resolution; on frames of at least 240 rows and columns
        the measurement check runs on every 2nd pixel (a window of ``(check_px + 1) // 2``
        samples each side; a local mean of at least 2 samples where the full-resolution rule asks
        6 pixels) and each sample decides its 2 x 2 pixels: a quarter of its work."""
        st = self._state
        h, w = depth.shape
        warped = reproject_depth(st.depth, st.intrinsics, st.pose, intrinsics, pose, (h, w))
        have = warped > 0
        if self.edge_px > 0 and have.any():
            k = np.ones((2 * self.edge_px + 1,) * 2, np.uint8)
            lo = cv2.erode(cv2.add(warped, cv2.threshold(warped, 0, 1e9, cv2.THRESH_BINARY_INV)[1]), k)  # misses: 1e9
            hi = cv2.dilate(warped, k)
            have &= hi <= lo * np.float32(1.0 + self.delta)
        s = 2 if min(h, w) >= 240 else 1
        hq, wq, dq = (have, warped, depth) if s == 1 else (h_[::2, ::2] for h_ in (have, warped, depth))
        both = hq & (dq > 0)
        if self.check_px > 0 and both.any():
            rel = np.abs(wq - dq)
            rel /= np.maximum(dq, np.float32(1e-3))
            rel *= both
            half = self.check_px if s == 1 else (self.check_px + 1) // 2
            win = (2 * half + 1,) * 2
            num = cv2.boxFilter(rel, -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
            den = cv2.boxFilter(both.view(np.uint8), cv2.CV_16U, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
            e = 4 // s  # the frame's typical disagreement (every 4th pixel), where too few pixels agree locally
            sub = rel[::e, ::e][both[::e, ::e]]
            typical = float(np.median(sub if sub.size >= 100 else rel[both]))
            local = num / np.maximum(den, 1).astype(np.float32)
            agree = np.where(den > (5 if s == 1 else 1), local <= self.check_rel, typical <= self.check_rel)
            if s > 1:  # each sample decides its 2 x 2 pixels (an exact 2x nearest resize)
                agree = cv2.resize(agree.view(np.uint8), (2 * agree.shape[1], 2 * agree.shape[0]),
                                   interpolation=cv2.INTER_NEAREST)[:h, :w].view(bool)
            have &= agree
        warped *= have  # 0 where dropped (and where no point landed: 0 already)
        return warped

    def _history(self, rgb_lr, depth, intrinsics, pose, out_intr, out_shape, scale):
        """This frame's pose and the warped history at the output's size (None where there is
        none): everything the blend needs that does not depend on this frame's repair."""
        pose = self._pose(rgb_lr, depth, intrinsics, pose)
        st = self._state
        if st is None or pose is None or st.pose is None or st.depth.shape != out_shape:
            return pose, None
        lr = depth if scale == 1 else cv2.resize(depth, out_shape[::-1], interpolation=cv2.INTER_NEAREST)
        return pose, self.warped_history(lr, out_intr, pose)

    def repair(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray | None = None,
               keep_measured: bool = True, scale: int = 1, grid: str = "center"):
        """Repair one frame of the sequence (depth metres, 0 = missing; colour at its size or
        ``scale`` times larger; ``intrinsics`` of the depth; ``pose`` 4x4 camera-to-world or None).
        Returns the repairer's :class:`RepairResult` (``scale`` > 1: super-resolved on ``grid``,
        the history kept at the output's resolution) with the smoothed fills and
        ``timings_ms["temporal"]``: the wall time the history adds to the repair. The pose
        (odometry where asked) and the warped history depend only on the input and the previous
        output, so they are computed on a second thread while the repairer runs (NumPy, OpenCV
        and the z-buffer's scatter release the GIL): on a machine with a core to spare for them,
        what remains after the repair is the blend."""
        import time

        if intrinsics is None:
            raise RgbdError("temporal repair needs the camera intrinsics: give --camera NAME (or a recording with them)")
        depth = np.asarray(depth, np.float32)
        t0 = time.perf_counter()
        rgb_lr = rgb if rgb.shape[:2] == depth.shape else cv2.resize(rgb, depth.shape[::-1], interpolation=cv2.INTER_AREA)
        out_intr = intrinsics if scale == 1 else intrinsics.scaled(scale, grid)
        out_shape = (depth.shape[0] * scale, depth.shape[1] * scale)
        job = self._worker.submit(self._history, rgb_lr, depth, intrinsics, pose, out_intr, out_shape, scale)
        t1 = time.perf_counter()
        try:
            res = self.repairer.repair(rgb, depth, scale=scale, keep_measured=keep_measured, grid=grid)
        finally:
            t2 = time.perf_counter()
            given, (pose, prior) = pose, job.result()
        if prior is not None and prior.shape == res.depth.shape:
            out = np.array(res.depth, np.float32)  # a copy: the blend works on the filled pixels alone
            flat = out.reshape(-1)
            idx = np.flatnonzero(res.filled)
            fill = flat[idx]
            step = prior.reshape(-1)[idx] - fill  # toward the history: alpha * fill + (1 - alpha) * history
            use = np.abs(step) <= self.delta * fill
            if self.delta >= 1.0:  # a missing history (0) would pass
                use &= step > -fill
            step *= use
            step *= np.float32(1.0 - self.alpha)
            flat[idx] = fill + step
            res.depth = out
            self.stats["smoothed_px"] += int(np.count_nonzero(use))
        elif self._state is not None:
            self.stats["restarts"] += 1
        self.stats["filled_px"] += int(np.count_nonzero(res.filled))
        self.stats["frames"] += 1
        self._state = _State(res.depth.copy(), out_intr, pose, given, rgb_lr, depth)
        res.timings_ms["temporal"] = 1e3 * ((t1 - t0) + (time.perf_counter() - t2))
        return res
