"""Depth re-projection between cameras (rgbd_repair.core.geometry.reproject_depth), the measurement under
the temporal-consistency benchmark (benchmarks/temporal_consistency.py): hand-computed values only."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from rgbd_repair.core.errors import RgbdError
from rgbd_repair.core.geometry import Intrinsics, reproject_depth

H, W = 8, 10
# The principal point at the image centre: a half turn about the optical axis maps pixel
# (u, v) to (W-1-u, H-1-v) exactly.
K = Intrinsics(20.0, 20.0, (W - 1) / 2, (H - 1) / 2)
EYE = np.eye(4)


def pose(R=None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def test_identity_pose_returns_the_input_on_valid_pixels():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.3] = 0.0
    out = reproject_depth(depth, K, EYE, K, EYE, (H, W))
    assert out.dtype == np.float32 and out.shape == (H, W)
    valid = depth > 0
    np.testing.assert_allclose(out[valid], depth[valid], rtol=1e-6)
    assert (out[~valid] == 0).all()
    # the same relative pose, both cameras moved together, changes nothing
    T = pose(np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), (1.0, -2.0, 0.5))
    np.testing.assert_allclose(reproject_depth(depth, K.K, T, K.K, T, (H, W)), out, rtol=1e-6)
    # NaN, infinite and negative depths are missing, not points (including the principal ray's column)
    bad = depth.copy()
    bad[0, :3], bad[1, :3], bad[2, :3] = np.nan, np.inf, -1.0
    bad[:, 4] = np.inf
    K0 = Intrinsics(20.0, 20.0, 4.0, 3.0)  # column 4 and row 3 are the principal ray's
    out_bad = reproject_depth(bad, K0, EYE, K0, pose(t=(0.0, 0.0, 0.1)), (H, W))
    assert np.isfinite(out_bad).all() and (out_bad >= 0).all()


def test_translation_along_the_optical_axis_changes_depth_by_minus_t():
    depth = np.full((H, W), 2.0, np.float32)  # a wall 2 m ahead
    out = reproject_depth(depth, K, EYE, K, pose(t=(0, 0, 0.5)), (H, W))  # the camera steps 0.5 m forward
    hit = out > 0
    np.testing.assert_allclose(out[hit], 1.5, rtol=1e-6)
    # the wall looks larger: pixel (u, v) lands at c + (u - c) * 2 / 1.5, so the pixels at
    # offsets -3, 0, +3 from the centre column land at -4, 0, +4 (rows likewise); between them, cracks
    # by hand: column u lands on rint(4.5 + (u - 4.5) * 4 / 3), row v on rint(3.5 + (v - 3.5) * 4 / 3);
    # the outermost ones spill past the border
    cols = {int(np.rint(4.5 + (u - 4.5) * 4 / 3)) for u in range(W)} & set(range(W))
    rows = {int(np.rint(3.5 + (v - 3.5) * 4 / 3)) for v in range(H)} & set(range(H))
    assert set(np.nonzero(hit.any(0))[0]) == cols and set(np.nonzero(hit.any(1))[0]) == rows
    assert hit.sum() == len(cols) * len(rows) < H * W  # each landing pixel is one source pixel; cracks between
    assert out[0, 0] == pytest.approx(1.5)  # from source pixel (1, 1): rint(4.5 - 3.5 * 4 / 3) = 0, rint(3.5 - 2.5 * 4 / 3) = 0
    # stepping back 0.5 m instead: 2.5 m everywhere the wall lands
    back = reproject_depth(depth, K, EYE, K, pose(t=(0, 0, -0.5)), (H, W))
    np.testing.assert_allclose(back[back > 0], 2.5, rtol=1e-6)


def test_half_turn_about_the_optical_axis_flips_the_image():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 4.0, (H, W)).astype(np.float32)
    depth[2, 3] = 0.0
    Rz = np.diag([-1.0, -1.0, 1.0])  # 180 degrees about z
    out = reproject_depth(depth, K, EYE, K, pose(Rz), (H, W))
    np.testing.assert_allclose(out, depth[::-1, ::-1], rtol=1e-6)
    assert out[H - 1 - 2, W - 1 - 3] == 0.0


@pytest.mark.parametrize("side", [1, -1])
def test_occlusion_keeps_the_nearer_surface(side):
    # The destination camera 0.1 m to the right (side 1; left: -1), fx 20: a point at depth z
    # shifts 2 / z pixels left (right). Depth 1 m shifts 2 px, depth 2 m 1 px, so a point at 1 m
    # and one at 2 m beside it land on one pixel, the nearer after the farther in raster order
    # (side 1: u=6 at 1 m and u=5 at 2 m land on u=4) or before it (side -1: u=2 and u=3 on 4).
    depth = np.zeros((H, W), np.float32)
    near_u, far_u = 4 + 2 * side, 4 + side
    depth[3, near_u], depth[3, far_u] = 1.0, 2.0
    depth[5, 4] = 2.0  # alone: lands on u = 4 - side, row 5
    out = reproject_depth(depth, K, EYE, K, pose(t=(0.1 * side, 0, 0)), (H, W))
    assert out[3, 4] == pytest.approx(1.0)
    assert out[5, 4 - side] == pytest.approx(2.0)
    assert np.count_nonzero(out) == 2  # the farther point of the pair is hidden
    # the same pair swapped in depth: now the one at 2 m shifts 1 px, the one at 1 m 2 px: no clash
    depth[3, near_u], depth[3, far_u] = 2.0, 1.0
    out = reproject_depth(depth, K, EYE, K, pose(t=(0.1 * side, 0, 0)), (H, W))
    assert np.count_nonzero(out) == 3


def test_other_destination_size_and_points_behind_the_camera():
    depth = np.full((H, W), 1.0, np.float32)
    # a destination camera 2 m ahead turned about y by 180 degrees, looking back: the wall is 1 m in front of it
    Ry = np.diag([-1.0, 1.0, -1.0])
    out = reproject_depth(depth, K, EYE, K, pose(Ry, (0, 0, 2.0)), (H, W))
    np.testing.assert_allclose(out[out > 0], 1.0, rtol=1e-6)
    assert (out > 0).sum() == H * W
    # 2 m ahead looking forward: the wall is behind it, nothing lands
    assert not reproject_depth(depth, K, EYE, K, pose(t=(0, 0, 2.0)), (H, W)).any()
    # a destination of another size with its own intrinsics: half the focal length and size
    K2 = Intrinsics(10.0, 10.0, (W / 2 - 1) / 2, (H / 2 - 1) / 2)
    small = reproject_depth(depth, K, EYE, K2, EYE, (H // 2, W // 2))
    assert small.shape == (H // 2, W // 2) and (small == 1.0).all()


def test_bad_arguments_name_the_problem():
    d = np.ones((H, W), np.float32)
    with pytest.raises(RgbdError, match="4x4"):
        reproject_depth(d, K, np.eye(3), K, EYE, (H, W))
    with pytest.raises(RgbdError, match="3x3"):
        reproject_depth(d, np.eye(4), EYE, K, EYE, (H, W))
    with pytest.raises(RgbdError, match="2-D"):
        reproject_depth(d[None], K, EYE, K, EYE, (H, W))


def test_values_ride_with_their_points():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 4.0, (H, W)).astype(np.float32)
    vals = np.arange(H * W, dtype=np.float32).reshape(H, W) - 7.5  # negative values too
    out, carried = reproject_depth(depth, K, EYE, K, EYE, (H, W), values=vals)
    np.testing.assert_array_equal(out, reproject_depth(depth, K, EYE, K, EYE, (H, W)))
    np.testing.assert_array_equal(carried, vals)
    Rz = np.diag([-1.0, -1.0, 1.0])  # a half turn: pixel (u, v) -> (W-1-u, H-1-v)
    out, carried = reproject_depth(depth, K, EYE, K, pose(Rz), (H, W), values=vals)
    np.testing.assert_array_equal(carried, vals[::-1, ::-1])
    # the occlusion case: the nearer point's value wins, and none lands where no point does
    d = np.zeros((H, W), np.float32)
    d[3, 6], d[3, 5] = 1.0, 2.0  # both land on (3, 4) with the camera 0.1 m to the right
    v = np.zeros((H, W), np.float32)
    v[3, 6], v[3, 5] = 11.0, 22.0
    out, carried = reproject_depth(d, K, EYE, K, pose(t=(0.1, 0, 0)), (H, W), values=v)
    assert out[3, 4] == pytest.approx(1.0) and carried[3, 4] == 11.0
    assert np.count_nonzero(carried) == 1
    with pytest.raises(RgbdError, match="values must be one float per source pixel"):
        reproject_depth(depth, K, EYE, K, EYE, (H, W), values=vals[1:])
    with pytest.raises(RgbdError, match="values must be one float per source pixel"):
        reproject_depth(depth, K, EYE, K, EYE, (H, W), values=np.stack([vals, vals], -1))


# ----------------------------------------------------------------------------- TemporalRepairer

class ConstantFill:
    """A repairer of the Repairer interface whose fill is one value per call (the next of ``fills``):
    the blend's reference values are then the formula's, by hand; ``seconds``: how long a repair
    takes (a sleep, as a network's would leave the history thread time to run)."""

    def __init__(self, fills, seconds=0.0):
        self.fills, self.seconds = list(fills), seconds

    def repair(self, rgb, depth, scale=1, keep_measured=True, grid="center"):
        from rgbd_repair.pipeline.repairer import RepairResult

        time.sleep(self.seconds)
        hole = depth <= 0
        out = np.where(hole, self.fills.pop(0), depth).astype(np.float32)
        return RepairResult(out, rgb.copy(), hole, 1, {}, ~hole)


WALL = 2.0
KT = Intrinsics(40.0, 40.0, 31.5, 23.5)


def wall_frame(hole=(slice(16, 32), slice(24, 40))):
    depth = np.full((48, 64), WALL, np.float32)
    depth[hole] = 0.0
    return np.zeros((48, 64, 3), np.uint8), depth


def hole_distance(depth):
    """Pixels from each pixel to the nearest measured one, as the blend reads it (OpenCV's L2
    distance transform, 3x3 mask)."""
    import cv2

    return cv2.distanceTransform((depth <= 0).astype(np.uint8), cv2.DIST_L2, 3)


def test_fills_blend_with_the_warped_history_by_the_formula():
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, depth = wall_frame()
    a, r = 0.02, 0.008
    seq = TemporalRepairer(ConstantFill([WALL, 2.4, 2.2]), fill_error=a, registration=r)
    seq.repair(rgb, depth, KT, EYE)  # frame 0: the hole filled with the wall's own depth
    moved = pose(t=(0.05, 0.0, 0.0))  # 5 cm sideways: the wall stays 2 m away, one pixel of shift
    r1 = seq.repair(rgb, depth, KT, moved)
    hole = depth <= 0
    inner = np.zeros_like(hole)
    inner[18:30, 26:38] = True  # away from the hole's border and the warp's seam
    # by the formula: v_fill = a^2 d (d: pixels to the nearest measurement); the history is frame 0's
    # fill of the pixel one to the right (the camera moved right), its variance a^2 d there plus r^2
    # (the warp agrees with every measurement: the registration term is its floor)
    d = hole_distance(depth)
    v_fill, v_hist = a * a * d, a * a * np.roll(d, -1, axis=1) + r * r
    w_hist = v_fill / (v_fill + v_hist)
    expect = 2.4 + w_hist * (WALL - 2.4)
    np.testing.assert_allclose(r1.depth[inner], expect[inner], rtol=1e-5)
    np.testing.assert_array_equal(r1.depth[~hole], depth[~hole])  # measured pixels never change
    assert r1.filled[hole].all() and not r1.filled[~hole].any()
    # frame 2: the history now carries the blend's variance, v_fill v_hist / (v_fill + v_hist)
    v1 = v_fill * v_hist / (v_fill + v_hist)
    v_hist2 = v1 + r * r  # the camera did not move between frames 1 and 2: no shift
    w2 = v_fill / (v_fill + v_hist2)
    r2 = seq.repair(rgb, depth, KT, moved)
    np.testing.assert_allclose(r2.depth[inner], (2.2 + w2 * (r1.depth - 2.2))[inner], rtol=1e-5)
    assert (w2[inner] > w_hist[inner]).all()  # a history that averaged two fills counts for more
    assert seq.stats["frames"] == 3 and seq.stats["restarts"] == 0 and seq.stats["smoothed_px"] >= inner.sum()
    assert "temporal" in r2.timings_ms


def test_history_that_the_measurements_contradict_is_dropped():
    """The scene moved (the wall now measured at 3 m): the warped 2 m history disagrees with every
    measurement, so the new fill stands alone however large the difference."""
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, depth = wall_frame()
    seq = TemporalRepairer(ConstantFill([WALL, 5.0]))
    seq.repair(rgb, depth, KT, EYE)
    moved = np.where(depth > 0, 3.0, 0.0).astype(np.float32)
    r = seq.repair(rgb, moved, KT, EYE)
    np.testing.assert_allclose(r.depth[depth <= 0], 5.0)
    assert seq.stats["smoothed_px"] == 0


def test_history_is_not_used_next_to_a_warped_depth_step():
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, _ = wall_frame()
    step = np.full((48, 64), WALL, np.float32)
    step[:, 32:] = 4.0  # the wall steps back to 4 m at column 32: measured whole in frame 0
    holed = step.copy()
    holed[16:32, 20:44] = 0.0  # frame 1 misses a patch across the step
    a, r = 0.02, 0.008
    seq = TemporalRepairer(ConstantFill([0.0, 3.0]), fill_error=a, registration=r, delta=0.5, edge_px=3)
    seq.repair(rgb, step, KT, EYE)
    hist, var = seq.warped_history(holed, KT, EYE)
    res = seq.repair(rgb, holed, KT, EYE)
    # a pixel whose 7x7 window holds both sides (columns 29-34) has no history; the others do
    assert (hist[:, 29:35] == 0).all() and (hist[:, :29] == WALL).all() and (hist[:, 35:] == 4.0).all()
    # measured in frame 0 (variance 0) and confirmed exactly by frame 1's measurements: r^2
    np.testing.assert_allclose(var[hist > 0], r * r, rtol=1e-6)
    np.testing.assert_allclose(res.depth[20, 29:35], 3.0)  # the fill stands at the seam
    v_fill = a * a * hole_distance(holed)[20]
    w = v_fill / (v_fill + r * r)
    np.testing.assert_allclose(res.depth[20, 35:44], (3.0 + w * (4.0 - 3.0))[35:44], rtol=1e-6)
    np.testing.assert_allclose(res.depth[20, 20:29], (3.0 + w * (WALL - 3.0))[20:29], rtol=1e-6)


def test_a_frame_without_a_pose_restarts_the_history():
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, depth = wall_frame()
    seq = TemporalRepairer(ConstantFill([WALL, 2.4]), odometry=False)
    seq.repair(rgb, depth, KT, EYE)
    r = seq.repair(rgb, depth, KT, None)
    np.testing.assert_allclose(r.depth[depth <= 0], 2.4)
    assert seq.stats["restarts"] == 1
    with pytest.raises(RgbdError, match="intrinsics"):
        seq.repair(rgb, depth, None, EYE)
    with pytest.raises(RgbdError, match="fill_error"):
        TemporalRepairer(ConstantFill([]), fill_error=0.0)


def test_odometry_tracks_a_sequence_without_poses(random_weights):
    """Open3D's RGB-D odometry (the real library) gives the poses; a real network fills."""
    pytest.importorskip("open3d", reason="the 'mesh' extra (open3d) is not installed")
    from rgbd_repair.data.synthetic import demo_frame
    from rgbd_repair.pipeline.repairer import Repairer
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    f = demo_frame(160, 120, seed=0)
    seq = TemporalRepairer(Repairer.from_pretrained(random_weights))
    first = seq.repair(f.rgb, f.depth_raw, f.intrinsics)
    second = seq.repair(f.rgb, f.depth_raw, f.intrinsics)  # the camera did not move
    assert seq.stats["odometry_lost"] == 0 and seq.stats["restarts"] == 0 and seq.stats["smoothed_px"] > 0
    measured = f.depth_raw > 0
    np.testing.assert_array_equal(second.depth[measured], f.depth_raw[measured])
    # the same fill blended with itself re-projected through the identity: unchanged where smoothed
    assert np.median(np.abs(second.depth - first.depth)[second.filled]) < 1e-3


def test_refine_pose_corrects_a_given_motion_the_frames_contradict():
    """External poses off by 3 cm (the camera did not move; the poses say it did): with
    ``refine_pose`` Open3D's odometry, started at the given motion, finds the frames' own."""
    pytest.importorskip("open3d", reason="the 'mesh' extra (open3d) is not installed")
    from rgbd_repair.data.synthetic import demo_frame
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    f = demo_frame(160, 120, seed=0)
    wrong = pose(t=(0.03, 0.0, 0.0))
    for refine, moved, tol in ((False, 0.03, 1e-9), (True, 0.0, 0.01)):
        seq = TemporalRepairer(ConstantFill([1.0, 1.0]), refine_pose=refine)
        seq.repair(f.rgb, f.depth_raw, f.intrinsics, EYE)
        seq.repair(f.rgb, f.depth_raw, f.intrinsics, wrong)
        assert seq.stats["refine_failed"] == 0 and seq.stats["restarts"] == 0
        # the pose the history was warped with: the given one, or the refined (3 cm off -> within 1 cm)
        assert np.linalg.norm(seq._state.pose[:3, 3] - (moved, 0.0, 0.0)) < tol
        assert np.array_equal(seq._state.given, wrong)


def test_checks_on_every_2nd_pixel_keep_the_full_resolution_rule():
    """Frames of 240 x 240 and more are checked on every 2nd pixel. Against the rule at full
    resolution, computed here from its definition: the history is dropped wherever a warped
    discontinuity of more than delta lies within edge_px, and over measurements that disagree with
    it by more than check_rel; it is kept, the full-resolution warp itself, everywhere else two
    pixels away from either."""
    import cv2

    from rgbd_repair.pipeline.temporal import TemporalRepairer

    h, w = 240, 320
    K2 = Intrinsics(260.0, 260.0, 159.5, 119.5)
    depth = np.full((h, w), 2.0, np.float32)
    depth[60:180, 100:160] = 1.0  # a box in front of a wall
    moved = pose(t=(0.02, 0.0, 0.0))
    warped = reproject_depth(depth, K2, EYE, K2, moved, (h, w))
    have = warped > 0
    cur = warped.copy()  # what the moved camera measures (its cracks and disocclusions missing)
    cur[90:150, 180:260] = 0.0  # a hole on the wall
    cur[190:, 230:] *= 1.05  # measurements that disagree with the history by 5 %
    seq = TemporalRepairer(ConstantFill([1.8]))
    seq.repair(np.zeros((h, w, 3), np.uint8), depth, K2, EYE)
    prior, var = seq.warped_history(cur, K2, moved)

    def near_edge(edge_px):  # a warped discontinuity of more than delta (0.5) within edge_px
        k = np.ones((2 * edge_px + 1,) * 2, np.uint8)
        return cv2.dilate(warped, k) > cv2.erode(np.where(have, warped, 1e9).astype(np.float32), k) * 1.5

    assert not prior[~have | near_edge(3)].any()
    disagree = np.zeros((h, w), bool)
    disagree[190:, 230:] = True
    near_disagree = cv2.dilate(disagree.view(np.uint8), np.ones((2 * 9 + 1,) * 2, np.uint8)).view(bool)
    assert not prior[199:, 239:].any()  # check_px (7) and more inside the disagreeing measurements
    keep = have & ~near_edge(5) & ~near_disagree
    assert keep[90:150, 180:260].mean() > 0.95  # the hole on the wall
    np.testing.assert_array_equal(prior[keep], warped[keep])
    # frame 0 was measured whole (variance 0) and the measurements around agree exactly there: the
    # history's variance is the registration floor's square
    np.testing.assert_allclose(var[keep], seq.registration ** 2, rtol=1e-6)


def test_errors_on_either_thread_reach_the_caller_and_the_history_goes_on():
    """The pose and warped history run on a second thread during the repair: an error of the
    repairer, or of the history (here an unusable pose), is raised by repair() itself, and the
    next frame is repaired as before."""
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, depth = wall_frame()
    seq = TemporalRepairer(ConstantFill([WALL]))  # one fill: the second repair's pop fails
    seq.repair(rgb, depth, KT, EYE)
    with pytest.raises(IndexError):
        seq.repair(rgb, depth, KT, EYE)
    seq.repairer.fills = [WALL, WALL]
    with pytest.raises(RgbdError, match="T_dst_to_world"):
        seq.repair(rgb, depth, KT, np.full((4, 4), np.nan))
    res = seq.repair(rgb, depth, KT, pose(t=(0.01, 0.0, 0.0)))
    assert res.filled.any() and seq.stats["frames"] == 2 and seq.stats["smoothed_px"] > 0


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's scheduling policy")
def test_the_history_thread_runs_at_idle_priority():
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    seq = TemporalRepairer(ConstantFill([WALL]))
    assert seq._worker.submit(os.sched_getscheduler, 0).result() == os.SCHED_IDLE
    assert os.sched_getscheduler(0) != os.SCHED_IDLE  # the caller's thread keeps its own


def _starved_run(block):
    """A reference output of a moved frame (twice), and a TemporalRepairer's where ``block`` keeps
    its history thread from finishing that frame's history (the idle-priority thread starved)."""
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, depth = wall_frame()
    moved = pose(t=(0.05, 0.0, 0.0))
    ref = TemporalRepairer(ConstantFill([WALL, 2.4, 2.2], seconds=0.05))
    ref.repair(rgb, depth, KT, EYE)
    expect = [ref.repair(rgb, depth, KT, moved).depth for _ in range(2)]
    if ref.stats["history_inline"]:  # 50 ms of repair and still no time for the idle-priority thread
        pytest.skip("every core is busy with other work: the idle-priority history thread got no time in "
                    "50 ms of repair, so a starved thread cannot be told from a busy machine; rerun on an idle one")
    seq = TemporalRepairer(ConstantFill([WALL, 2.4, 2.2], seconds=0.05))
    seq.repair(rgb, depth, KT, EYE)
    gate = threading.Event()
    first = seq._worker
    block(seq, gate)
    seq._history_cpu_s = 0.0
    try:
        out = seq.repair(rgb, depth, KT, moved).depth
    finally:
        gate.set()
    assert seq.stats["history_inline"] == 1 and seq.stats["smoothed_px"] > 0
    np.testing.assert_array_equal(out, expect[0])  # computed on the frame's own thread: the same
    np.testing.assert_array_equal(seq.repair(rgb, depth, KT, moved).depth, expect[1])
    assert seq.stats["history_inline"] == 1  # the next frame's history on the thread again
    return seq, first


def test_a_history_the_idle_thread_has_not_started_is_computed_by_the_frame_without_waiting():
    """Where other work keeps every core busy the idle-priority thread may not have started the
    history when the repair ends (here: it is busy): the frame cancels it and computes the history
    itself at once, the same output, counted in ``stats["history_inline"]``."""
    seq, first = _starved_run(lambda seq, gate: seq._worker.submit(gate.wait, 10))
    assert seq._worker is first  # nothing was left running on it


def test_a_history_started_then_starved_is_abandoned_after_twice_its_cpu_time():
    """A history the thread started but does not finish within twice the last one's CPU time
    (+5 ms) is abandoned to it, the frame computes its own, and the next frame uses a new thread."""
    def block(seq, gate):
        history = seq._history

        def slow(*args):  # on the history thread: started, then held
            if threading.current_thread() is not threading.main_thread():
                gate.wait(10)
            return history(*args)

        seq._history = slow

    seq, first = _starved_run(block)
    assert seq._worker is not first


def test_after_starving_on_most_recent_frames_the_history_runs_at_normal_priority():
    """Where other processes keep the cores (here: the idle thread is held), a frame computes its
    history itself; after about 3 such frames in a row the next ``NORMAL_FRAMES`` frames' histories
    run on a thread of normal priority (its fair share of a busy machine), with the same output."""
    from rgbd_repair.pipeline.temporal import TemporalRepairer

    rgb, depth = wall_frame()
    moves = [pose(t=(0.01 * i, 0.0, 0.0)) for i in range(6)]
    fills = [WALL, 2.4, 2.2, 2.3, 2.1, 2.5]
    ref = TemporalRepairer(ConstantFill(fills, seconds=0.02))
    expect = [ref.repair(rgb, depth, KT, m).depth for m in moves]
    seq = TemporalRepairer(ConstantFill(fills, seconds=0.02))
    gate = threading.Event()
    seq._worker.submit(gate.wait, 10)  # the idle thread held: it starts nothing
    try:
        for i, m in enumerate(moves):
            np.testing.assert_array_equal(seq.repair(rgb, depth, KT, m).depth, expect[i])
            if i == 2:
                assert seq.stats["history_inline"] == 3 and seq._normal_left == seq.NORMAL_FRAMES
    finally:
        gate.set()
    assert seq.stats["history_inline"] == 3 and seq.stats["history_normal"] == 3
    assert seq._normal_left == seq.NORMAL_FRAMES - 3
    if hasattr(os, "SCHED_IDLE"):
        assert seq._normal.submit(os.sched_getscheduler, 0).result() != os.SCHED_IDLE
