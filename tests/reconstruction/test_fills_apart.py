"""Fills fused apart from the measurements: a wrong fill never erases or floats in front of what
a camera measured, the measured surface is exactly the raw frames' fusion, and a fill of space no
camera measured is kept (the map more complete than raw)."""

import numpy as np
import pytest

from rgbd_repair.core.geometry import Intrinsics
from rgbd_repair.io.recordings import RecordedFrame
from rgbd_repair.reconstruction.freespace import MeasuredViews, min_pool

pytest.importorskip("open3d", reason="the 'mesh' extra (Open3D) is not installed")

W, H, Z = 160, 120, 2.0
K = Intrinsics(130.0, 130.0, 79.5, 59.5, W, H)


def _scene():
    """Two cameras 5 cm apart facing a wall 2 m away. Camera A misses a patch in the middle, which
    its repair fills 50 cm in front of the wall (wrong: B measured the wall there); both miss the
    16 columns at the left, filled at the wall's depth (right, and seen by no camera)."""
    frames, filled = [], {}
    for i, x in enumerate((0.0, 0.05)):
        pose = np.eye(4)
        pose[0, 3] = x
        measured = np.full((H, W), Z, np.float32)
        measured[:, :16] = 0
        fill = measured.copy()
        fill[:, :16] = Z
        if i == 0:
            measured[40:80, 60:100] = 0
            fill[40:80, 60:100] = 1.5
        frames.append(RecordedFrame(np.full((H, W, 3), 120, np.uint8), measured, i / 30.0, K, pose, i, f"{i}"))
        filled[i] = fill
    return frames, filled


def _fuse(fills, depth_fn=True):
    from rgbd_repair.reconstruction.fusion import fuse_frames

    frames, filled = _scene()
    return fuse_frames(frames, voxel=0.02, max_depth=4.0, odometry=False, fills=fills,
                       depth_fn=(lambda f: filled[f.index]) if depth_fn else None)


def test_a_wrong_fill_floats_in_one_volume_and_is_dropped_apart():
    together = np.asarray(_fuse("together").cloud.points)
    assert (np.abs(together[:, 2] - 1.5) < 0.05).sum() > 100  # the fill's patch, in front of the measured wall
    res = _fuse("apart")
    pts = np.asarray(res.cloud.points)
    assert (pts[:, 2] < Z - 0.08).sum() == 0  # camera B saw through it: gone
    behind = (np.abs(pts[:, 0]) < 0.15) & (np.abs(pts[:, 1]) < 0.15)
    assert behind.sum() > 100 and np.allclose(pts[behind, 2], Z, atol=0.03)  # the wall behind it, as measured
    assert res.fill_points > 0 and res.fill_points_dropped > 0


def test_the_measured_surface_is_the_raw_fusion_and_unseen_fills_add_to_it():
    raw = _fuse("apart", depth_fn=False)
    res = _fuse("apart")
    rv, v = np.asarray(raw.mesh.vertices), np.asarray(res.mesh.vertices)
    assert len(v) > len(rv) and np.array_equal(v[:len(rv)], rv)  # the measured surface first, bit for bit
    assert np.array_equal(np.asarray(res.mesh.triangles)[:len(raw.mesh.triangles)], np.asarray(raw.mesh.triangles))
    left = lambda p: (p[:, 0] < -1.02) & (np.abs(p[:, 2] - Z) < 0.03)  # noqa: E731  (no camera measured there)
    assert left(rv).sum() == 0 and left(v).sum() > 50


def test_min_pool_against_a_loop_on_odd_sizes():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 3.0, (23, 37)).astype(np.float32)
    d[rng.random(d.shape) < 0.5] = 0
    d[:4, :4] = 0
    got = min_pool(d, 4)
    assert got.shape == (5, 9)
    for r in range(5):
        for c in range(9):
            cell = d[4 * r:4 * r + 4, 4 * c:4 * c + 4]
            want = cell[cell > 0].min() if (cell > 0).any() else 0.0
            assert got[r, c] == want


def test_seen_through_is_space_in_front_of_a_measured_surface():
    views = MeasuredViews()
    views.add(np.full((H, W), Z, np.float32), K, np.eye(4))
    pts = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 1.97], [0.0, 0.0, 2.5], [5.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    assert views.seen_through(pts, 0.08).tolist() == [True, False, False, False, False]
    hole = np.full((H, W), Z, np.float32)
    hole[40:80, 60:100] = 0
    views = MeasuredViews()
    views.add(hole, K, np.eye(4))
    assert not views.seen_through(pts[:1], 0.08)[0]  # nothing measured along that ray
