"""Depth re-projection between cameras (rgbd_repair.geometry.reproject_depth), the measurement under
the temporal-consistency benchmark (benchmarks/temporal_consistency.py): hand-computed values only."""

from __future__ import annotations

import numpy as np
import pytest

from rgbd_repair.errors import RgbdError
from rgbd_repair.geometry import Intrinsics, reproject_depth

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
