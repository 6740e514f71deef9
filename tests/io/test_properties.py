"""Property-based tests (hypothesis): I/O round trips, operator invariants, the cascade's promise."""

import numpy as np
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rgbd_repair import io as rio
from rgbd_repair.data.holes import HoleGenerator, grow_hole_map
from rgbd_repair.nn.ops import depth_adaptive_masks, joint_bilateral_filter, region_adaptive_conv2d

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
shapes = st.tuples(st.integers(1, 23), st.integers(1, 23))


@SETTINGS
@given(fmt=st.sampled_from(["uint16_mm", "uint16_tum_5000", "uint16_scale4000", "uint8_nyu_10m", "sunrgbd_png",
                            "middlebury_disp8_dmin250"]), shape=shapes, data=st.data())
def test_integer_round_trip(tmp_path_factory, fmt, shape, data):
    f = rio.get_format(fmt)
    if f.kind == "sunrgbd":
        mm = data.draw(arrays(np.uint16, shape, elements=st.integers(0, 8191)))
        raw = (((mm.astype(np.uint32) << 3) | (mm.astype(np.uint32) >> 13)) & 0xFFFF).astype(np.uint16)
    elif f.bits == 8:
        raw = data.draw(arrays(np.uint8, shape))
    else:
        raw = data.draw(arrays(np.uint16, shape, elements=st.integers(0, 65534)))
    p = tmp_path_factory.mktemp("rt") / "d.png"
    rio.write_bytes_atomic(p, rio.images._encode_image(p, raw))
    rio.write_depth(p, rio.read_depth(p, fmt, validate=False), fmt)
    np.testing.assert_array_equal(rio.read_depth_raw(p), raw)


@SETTINGS
@given(shape=shapes, k=st.sampled_from([1, 3, 5, 7]), stride=st.sampled_from([1, 2]), p=st.floats(0, 1, allow_subnormal=False), seed=st.integers(0, 99))
def test_region_adaptive_finite_and_mask_never_shrinks(shape, k, stride, p, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, 2, *shape, generator=g) * 100
    m = (torch.rand(1, 1, *shape, generator=g) < p).float()
    y, nm = region_adaptive_conv2d(x, m, torch.randn(3, 2, k, k, generator=g), torch.randn(3, generator=g),
                                   stride=stride, padding=k // 2)
    assert torch.isfinite(y).all()
    if stride == 1:
        assert (nm >= m).all()
    elif k >= stride:  # every input pixel lies in some output window (not so for k=1 at stride 2)
        assert nm.sum() >= min(m.sum(), 1) * (1 if m.any() else 0)


@SETTINGS
@given(shape=shapes, seed=st.integers(0, 99))
def test_bilateral_and_masks_are_bounded(shape, seed):
    g = torch.Generator().manual_seed(seed)
    d = torch.rand(1, 1, *shape, generator=g) * 5
    d[torch.rand(1, 1, *shape, generator=g) < 0.4] = 0
    rgb = torch.rand(1, 3, *shape, generator=g) * 255
    out = joint_bilateral_filter(d, rgb)
    assert torch.isfinite(out).all()
    if (d > 0).any():  # a weighted mean never leaves the range of its inputs
        assert out.max() <= d.max() + 1e-5 and out[out > 0].min() >= d[d > 0].min() - 1e-5
    masks = depth_adaptive_masks(d)
    assert ((masks == 0) | (masks == 1)).all() and (masks[:, 4] == 1).all()  # the centre is always kept


@SETTINGS
@given(shape=st.tuples(st.integers(8, 90), st.integers(8, 90)), seed=st.integers(0, 10_000))
def test_hole_masks_stay_inside_the_frame(small_frame, shape, seed):
    rng = np.random.default_rng(seed)
    real = rng.random(shape) < 0.1
    grown = grow_hole_map(real, rng)
    assert grown.shape == shape and grown.dtype == bool
    import cv2

    d = cv2.resize(small_frame.depth_true, shape[::-1], interpolation=cv2.INTER_NEAREST)
    rgb = cv2.resize(small_frame.rgb, shape[::-1], interpolation=cv2.INTER_NEAREST)
    m = HoleGenerator([real])(d, rgb, rng)
    assert m.shape == shape and m.any()


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(shape=st.tuples(st.integers(3, 40), st.integers(3, 40)), p=st.floats(0.05, 0.9, allow_subnormal=False), seed=st.integers(0, 99),
       completion_scale=st.sampled_from([1, 4]))
def test_cascade_preserves_measured_pixels(random_weights, shape, p, seed, completion_scale):
    rng = np.random.default_rng(seed)
    depth = (rng.random(shape) * 4 + 0.3).astype(np.float32)
    depth[rng.random(shape) < p] = 0
    depth.flat[0] = 1.0
    rgb = rng.integers(0, 256, (*shape, 3)).astype(np.uint8)
    rep = _cached(random_weights)
    rep.completion_scale = completion_scale  # full resolution, and the realtime weights' coarse grid
    rep.completion_reference = None  # that grid even on these small frames
    out = rep.repair(rgb, depth)
    m = depth > 0
    assert np.array_equal(out.depth[m], depth[m]) and np.isfinite(out.depth).all() and (out.depth > 0).all()


_REP = {}


def _cached(path):
    from rgbd_repair import Repairer

    if path not in _REP:
        _REP[path] = Repairer.from_pretrained(path)
    return _REP[path]
