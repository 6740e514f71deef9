"""Temporal repair of a sequence (``rgbd-repair repair --input ... --temporal``): each frame's fills
are pulled toward the previous output, re-projected into the frame with the camera poses (the
sequence's own, or Open3D's RGB-D odometry frame to frame where it has none).

Frame t is repaired on its own; the previous output is forward-warped into t
(:func:`rgbd_repair.core.geometry.reproject_depth`, a z-buffer). At a pixel missing in t's input, where
the warped value exists, is not within ``edge_px`` of a depth discontinuity of the warped map (a
small pose or time-stamp error puts either side's depth on the other) and agrees with t's own
measurements around it (the warp is confirmed there), the output is the two estimates weighted by
the inverse of their expected squared relative errors: the fill's, ``fill_error**2`` times its
distance in pixels from the nearest measured pixel of t (a fill's error grows with the square root
of that distance), and the history's, the variance it carried from t-1 (0 where t-1 measured
the pixel, the blend's where it was a fill) plus the squared mean relative disagreement of the warp
with t's measurements around the pixel (at least ``registration``): a per-pixel Kalman update,
whose variance goes on with the output. Elsewhere the fill stands. Measured pixels of t are never
changed.

Measured first and kept (SPEC "Temporal"; docs/RECORDINGS.md): giving the warped previous output to
the network as if measured made the hidden-pixel RMSE worse (a warped value is less accurate near
the holes than the network's own fill from the frame's context), so the history only pulls the
fill; a threshold on the disagreement between fill and history (librealsense's ``delta``) kept the
fills that were most wrong and cost RMSE, so a scene that moved is left to the measurement check.

Where a frame has no pose and odometry is off, or odometry does not converge, the frame is
repaired on its own and the history starts again from it (``stats["restarts"]``).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from ..core.errors import RgbdError
from ..core.geometry import Intrinsics, reproject_depth
from ..reconstruction.odometry import rgbd_odometry


def _idle_thread() -> None:
    """The history thread's initializer: Linux's ``SCHED_IDLE`` policy (sched(7)) for it and the
    threads it starts, so that it runs on the cycles the network's threads leave (their waits
    between operations, the GIL) instead of taking a core from them: on 2 cores, at normal
    priority its 20 ms a frame stalled the network's OpenMP team by about as much
    (docs/RECORDINGS.md, "Cost"). Elsewhere, or where the system refuses, the thread keeps its
    priority."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        pass


@dataclass
class _State:
    depth: np.ndarray        # the previous output, metres
    intrinsics: Intrinsics   # the output's
    pose: np.ndarray | None  # the pose the history is warped with (refined, when refine_pose)
    given: np.ndarray | None  # the frame's own pose, as given
    rgb: np.ndarray          # the raw frame (at the depth's size), for odometry
    raw: np.ndarray
    var: np.ndarray          # each output pixel's expected squared relative error (0 where measured)


class TemporalRepairer:
    """Wraps a :class:`rgbd_repair.pipeline.repairer.Repairer` for a sequence; call :meth:`repair` on its
    frames in order. ``fill_error``: the expected relative error of a fill one pixel from a
    measurement (it grows with the square root of the distance); ``registration``: the least
    expected relative error of the warped history; ``delta``, ``edge_px``: a relative step of more
    than ``delta`` within ``edge_px`` pixels marks a depth discontinuity of the warped map, where
    the history is not used. ``check_px``, ``check_rel``: the history is used only where, over the
    pixels measured in this frame within ``check_px`` (a (2 check_px + 1)-pixel square), it agrees
    with the measurement within ``check_rel`` (relative mean): the frame's own measurements confirm
    the warp there, and that mean is the history's expected error (where that square holds fewer
    than 6 such pixels, the frame's median stands in; on frames of at least 240 x 240 the check
    runs on every 2nd pixel, :meth:`warped_history`).
    ``odometry``: None tracks with Open3D's RGB-D odometry only where a frame has no pose, True
    always, False never (a frame without a pose then starts a new history).
    ``refine_pose``: the motion between two frames with given poses is refined by that odometry,
    started at it (external poses, e.g. motion capture, are registered to the depth only to a
    centimetre or so; where the odometry does not converge the given motion stands,
    ``stats["refine_failed"]``). The second thread runs at idle priority (``SCHED_IDLE`` on
    Linux); where other processes keep every core busy it may get no time at all, so a frame
    whose history it has not started 2 ms after the repair computes the history itself, and
    one whose history it started waits at most twice the CPU time the last warped history took
    (+5 ms) before doing the same (``stats["history_inline"]``); once that happens on most recent
    frames (about 3 in a row), the next ``NORMAL_FRAMES`` frames' histories run on a thread of
    normal priority, which takes its fair share of a busy machine (``stats["history_normal"]``),
    and then the idle one is tried again."""

    def __init__(self, repairer, fill_error: float = 0.02, registration: float = 0.008, delta: float = 0.5,
                 edge_px: int = 3, check_px: int = 7, check_rel: float = 0.02, odometry: bool | None = None,
                 refine_pose: bool = False, max_depth: float = 10.0) -> None:
        if not (fill_error > 0 and registration > 0):
            raise RgbdError(f"fill_error and registration (expected relative errors) must be positive, "
                            f"got {fill_error} and {registration}")
        if delta <= 0:
            raise RgbdError(f"delta (the relative depth step of a discontinuity) must be positive, got {delta}")
        self.repairer = repairer
        self.fill_error, self.registration = float(fill_error), float(registration)
        self.delta, self.edge_px = float(delta), int(edge_px)
        self.check_px, self.check_rel = int(check_px), float(check_rel)
        self.odometry, self.refine_pose = odometry, bool(refine_pose)
        self.max_depth = float(max_depth)
        # the history's threads (see repair()): at idle priority, and at normal priority for the
        # frames after the idle one starved on most recent frames (the machine busy elsewhere)
        self._worker = self._new_worker()
        self._normal = ThreadPoolExecutor(1, thread_name_prefix="rgbd-repair-temporal-normal")
        self._history_cpu_s = 0.05  # the CPU time of the last warped history (before any: 50 ms)
        self._starved = 0.0  # the recent share of frames on which the idle thread starved (a moving average)
        self._normal_left = 0  # frames left on the normal-priority thread
        self.reset()

    NORMAL_FRAMES = 30  # frames on the normal-priority thread once the idle one starves on most

    @staticmethod
    def _new_worker() -> ThreadPoolExecutor:
        return ThreadPoolExecutor(1, thread_name_prefix="rgbd-repair-temporal", initializer=_idle_thread)

    def reset(self) -> None:
        """Forget the history: the next frame is repaired on its own."""
        self._state: _State | None = None
        self.stats = {"frames": 0, "smoothed_px": 0, "filled_px": 0, "restarts": 0, "odometry_lost": 0,
                      "refine_failed": 0, "history_inline": 0, "history_normal": 0}

    def _pose(self, rgb, depth, intrinsics, pose):
        """``(pose, lost)``: this frame's camera-to-world pose (its own, tracked or refined by
        odometry, or None) and the ``stats`` key to count where odometry did not converge (or
        None)."""
        st = self._state
        track = self.odometry if self.odometry is not None else pose is None
        refine = not track and self.refine_pose and pose is not None and st is not None and st.given is not None
        if not (track or refine):
            return pose, None
        if st is None or st.pose is None:
            return (pose if pose is not None else np.eye(4)), None

        given = np.linalg.inv(st.given) @ pose if refine else None  # the motion the given poses say
        T = rgbd_odometry(rgb, depth, st.rgb, st.raw, intrinsics, self.max_depth, init=given)
        if T is None:
            return (st.pose @ given if refine else None), "refine_failed" if refine else "odometry_lost"
        return st.pose @ T, None

    def fill_variance(self, depth: np.ndarray) -> np.ndarray:
        """The expected squared relative error of a fill of ``depth``'s holes (0 = missing) at each
        pixel: ``fill_error**2`` times the distance in pixels to the nearest measured pixel
        (OpenCV's L2 distance transform, 3x3 mask: 0.955 for a pixel beside one), 0 at the
        measured pixels."""
        v = cv2.distanceTransform((depth <= 0).view(np.uint8), cv2.DIST_L2, 3)
        v *= np.float32(self.fill_error ** 2)
        return v

    def warped_history(self, depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(warped, variance)``: the previous output in this frame's camera (metres) beside this
        frame's ``depth`` (its input at the output's size, 0 = missing), 0 where none landed, near a
        warped depth discontinuity, or where this frame's measurements around disagree with it; and
        its expected squared relative error: the one it carried (0 where it was measured) plus the
        square of the local mean relative disagreement with this frame's measurements (at least
        ``registration``; inf where that disagreement fails the check). The warp and the
        discontinuity check run at full resolution; on frames of at least 240 rows and columns the
        measurement check runs on every 2nd pixel (a window of ``(check_px + 1) // 2`` samples each
        side; a local mean of at least 2 samples where the full-resolution rule asks 6 pixels) and
        each sample decides its 2 x 2 pixels: a quarter of its work."""
        st = self._state
        h, w = depth.shape
        warped, carried = reproject_depth(st.depth, st.intrinsics, st.pose, intrinsics, pose, (h, w), values=st.var)
        have = warped > 0
        if self.edge_px > 0 and have.any():
            k = np.ones((2 * self.edge_px + 1,) * 2, np.uint8)
            lo = cv2.erode(cv2.add(warped, cv2.threshold(warped, 0, 1e9, cv2.THRESH_BINARY_INV)[1]), k)  # misses: 1e9
            hi = cv2.dilate(warped, k)
            have &= hi <= lo * np.float32(1.0 + self.delta)
        reg = np.float32(self.registration)  # the history's expected relative error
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
            local = np.where(den > (5 if s == 1 else 1), local, np.float32(typical))
            # the history's variance from the disagreement, inf where it fails the check (dropped below)
            v_reg = np.maximum(local, reg)
            v_reg *= v_reg
            v_reg[local > self.check_rel] = np.inf
            if s > 1:  # each sample decides its 2 x 2 pixels (an exact 2x nearest resize)
                v_reg = cv2.resize(v_reg, (2 * v_reg.shape[1], 2 * v_reg.shape[0]), interpolation=cv2.INTER_NEAREST)[:h, :w]
            carried += v_reg
            have &= carried < np.inf
        else:
            carried += reg * reg
        warped *= have  # 0 where dropped (and where no point landed: 0 already)
        return warped, carried

    def _history(self, rgb_lr, depth, intrinsics, pose, out_intr, out_shape, scale):
        """Everything the blend needs that does not depend on this frame's repair, at the output's
        size: ``(pose, lost, variance, blend)``, this frame's pose and :meth:`_pose`'s ``lost``,
        the expected squared relative error of the output where the blend applies (the blend's,
        ``v_fill v_hist / (v_fill + v_hist)``; ``v_fill`` where there is no history; 0 where
        measured), and ``(warped, weight)``, the warped history and its weight ``v_fill / (v_fill
        + v_hist)`` (0 where there is none), or None without a history. It reads the state and
        writes only its own CPU time where it warped (it may run on the second thread, or be
        abandoned there, :meth:`repair`)."""
        c0 = time.thread_time()
        pose, lost = self._pose(rgb_lr, depth, intrinsics, pose)
        st = self._state
        lr = depth if scale == 1 else cv2.resize(depth, out_shape[::-1], interpolation=cv2.INTER_NEAREST)
        v_fill = self.fill_variance(lr)
        if st is None or pose is None or st.pose is None or st.depth.shape != out_shape:
            out = pose, lost, v_fill, None
        else:
            warped, v_hist = self.warped_history(lr, out_intr, pose)
            v_hist += v_fill
            weight = np.divide(v_fill, v_hist, out=v_hist)  # the history's weight: inverse variances
            weight *= warped > 0  # 0 where it has none
            out = pose, lost, v_fill - v_fill * weight, (warped, weight)
            self._history_cpu_s = time.thread_time() - c0  # a frame without a warp leaves it
        return out

    def _idle_result(self, job, repaired_at: float):
        """The idle-priority thread's history ``job`` once the repair ended at ``repaired_at``
        (``time.perf_counter()``), or None where the thread starved: not started 2 ms later
        (cancelled), or started and not done within twice the last history's CPU time (+5 ms;
        abandoned to it, the next frame gets a new thread). After about 3 starved frames in a row
        the next ``NORMAL_FRAMES`` histories go to the normal-priority thread."""
        start_by = repaired_at + 0.002  # the repair's threads let the cores go: an idle one starts it at once
        while not (job.running() or job.done()) and time.perf_counter() < start_by:
            time.sleep(0.0002)
        hist = None
        if not job.cancel():  # cancelled: not started, other work keeps every core
            try:
                hist = job.result(timeout=2 * self._history_cpu_s + 0.005)
            except TimeoutError:  # started, then starved: abandon it
                self._worker.shutdown(wait=False, cancel_futures=True)
                self._worker = self._new_worker()
        self._starved = 0.75 * self._starved + 0.25 * (hist is None)
        if self._starved > 0.5:  # starved on 3 frames in a row or so: other work keeps the cores
            self._starved, self._normal_left = 0.0, self.NORMAL_FRAMES
        return hist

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
        if intrinsics is None:
            raise RgbdError("temporal repair needs the camera intrinsics: give --camera NAME (or a recording with them)")
        depth = np.asarray(depth, np.float32)
        t0 = time.perf_counter()
        rgb_lr = rgb if rgb.shape[:2] == depth.shape else cv2.resize(rgb, depth.shape[::-1], interpolation=cv2.INTER_AREA)
        out_intr = intrinsics if scale == 1 else intrinsics.scaled(scale, grid)
        out_shape = (depth.shape[0] * scale, depth.shape[1] * scale)
        args = rgb_lr, depth, intrinsics, pose, out_intr, out_shape, scale
        idle = self._normal_left == 0
        if not idle:
            self._normal_left -= 1
            self.stats["history_normal"] += 1
        job = (self._worker if idle else self._normal).submit(self._history, *args)
        t1 = time.perf_counter()
        try:
            res = self.repairer.repair(rgb, depth, scale=scale, keep_measured=keep_measured, grid=grid)
        finally:
            t2 = time.perf_counter()
            hist = self._idle_result(job, t2) if idle else job.result()
            if hist is None:  # computed here, on the frame's own thread
                self.stats["history_inline"] += 1
                hist = self._history(*args)
        given, (pose, lost, var, blend) = pose, hist
        if lost is not None:
            self.stats[lost] += 1
        if blend is not None and blend[0].shape == res.depth.shape:
            warped, weight = blend
            out = np.array(res.depth, np.float32)  # a copy: the blend works on the filled pixels alone
            flat = out.reshape(-1)
            idx = np.flatnonzero(res.filled)
            fill = flat[idx]
            hist = warped.reshape(-1)[idx]
            w = weight.reshape(-1)[idx]
            hist -= fill
            hist *= w
            hist += fill
            flat[idx] = hist
            res.depth = out
            self.stats["smoothed_px"] += int(np.count_nonzero(w))
        elif self._state is not None:
            self.stats["restarts"] += 1
        self.stats["filled_px"] += int(np.count_nonzero(res.filled))
        self.stats["frames"] += 1
        self._state = _State(res.depth.copy(), out_intr, pose, given, rgb_lr, depth, var)
        res.timings_ms["temporal"] = 1e3 * ((t1 - t0) + (time.perf_counter() - t2))
        return res
