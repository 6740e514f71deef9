"""Each operator against a naive loop written straight from its formula (float64)."""

import numpy as np
import pytest
import torch

from rgbd_repair.nn.ops import (
    DepthAdaptiveConv2d,
    JointBilateralFilter,
    RegionAdaptiveConv2d,
    depth_adaptive_conv2d,
    depth_adaptive_masks,
    joint_bilateral_filter,
    region_adaptive_conv2d,
)

EPS = 1e-5


def naive_region_adaptive(x, m, w, b, stride, pad):
    B, C, H, W = x.shape
    O, _, k, _ = w.shape
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    mp = np.pad(m, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    Ho, Wo = (H + 2 * pad - k) // stride + 1, (W + 2 * pad - k) // stride + 1
    y = np.zeros((B, O, Ho, Wo))
    nm = np.zeros((B, 1, Ho, Wo))
    for bi in range(B):
        for i in range(Ho):
            for j in range(Wo):
                xs = xp[bi, :, i * stride : i * stride + k, j * stride : j * stride + k]
                ms = mp[bi, 0, i * stride : i * stride + k, j * stride : j * stride + k]
                M = EPS + ms.sum()
                for o in range(O):
                    y[bi, o, i, j] = b[o] + (ms[None] * w[o] * xs).sum() / M
                nm[bi, 0, i, j] = 1.0 if ms.any() else 0.0
    return y, nm


@pytest.mark.parametrize("hw", [(7, 11), (33, 47)])
@pytest.mark.parametrize("k", [3, 5, 7])
@pytest.mark.parametrize("stride", [1, 2])
def test_region_adaptive_matches_formula(hw, k, stride):
    rng = np.random.default_rng(k * 10 + stride)
    x = rng.normal(size=(2, 2, *hw))
    m = (rng.random((2, 1, *hw)) > 0.6).astype(np.float64)
    w = rng.normal(size=(3, 2, k, k))
    b = rng.normal(size=3)
    ref_y, ref_m = naive_region_adaptive(x, m, w, b, stride, k // 2)
    y, nm = region_adaptive_conv2d(*(torch.from_numpy(a) for a in (x, m, w, b)), stride=stride, padding=k // 2)
    np.testing.assert_allclose(y.numpy(), ref_y, atol=1e-5, rtol=1e-5)
    np.testing.assert_array_equal(nm.numpy(), ref_m)


def test_region_adaptive_all_invalid_gives_bias_and_empty_mask():
    x = torch.randn(1, 3, 9, 10)
    conv = RegionAdaptiveConv2d(3, 4, 3)
    with torch.no_grad():
        conv.bias.copy_(torch.arange(4.0))
    y, nm = conv(x, torch.zeros(1, 1, 9, 10))
    assert torch.allclose(y, torch.arange(4.0).view(1, 4, 1, 1).expand_as(y))
    assert nm.sum() == 0


def test_region_adaptive_mask_grows_by_the_window():
    m = torch.zeros(1, 1, 11, 11)
    m[0, 0, 5, 5] = 1
    _, nm = region_adaptive_conv2d(torch.ones(1, 1, 11, 11), m, torch.ones(1, 1, 5, 5), padding=2)
    assert nm.sum() == 25 and nm[0, 0, 3:8, 3:8].all()


def test_region_adaptive_per_channel_mask_equals_shared_mask():
    x = torch.randn(2, 4, 13, 9, dtype=torch.float64)
    m = (torch.rand(2, 1, 13, 9) > 0.5).double()
    w = torch.randn(3, 4, 3, 3, dtype=torch.float64)
    a, ma = region_adaptive_conv2d(x, m, w, padding=1)
    b, mb = region_adaptive_conv2d(x, m.expand(-1, 4, -1, -1), w, padding=1)
    assert torch.allclose(a, b) and torch.equal(ma, mb)


def test_region_adaptive_gradcheck():
    x = torch.randn(1, 2, 6, 7, dtype=torch.float64, requires_grad=True)
    m = (torch.rand(1, 1, 6, 7) > 0.4).double()
    w = torch.randn(2, 2, 3, 3, dtype=torch.float64, requires_grad=True)
    b = torch.randn(2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, w, b: region_adaptive_conv2d(x, m, w, b, 2, 1)[0], (x, w, b))


def naive_da_masks(d, k, t):
    B, _, H, W = d.shape
    r = k // 2
    out = np.zeros((B, k * k, H, W))
    for bi in range(B):
        for i in range(H):
            for j in range(W):
                o = 0
                for dy in range(-r, r + 1):
                    for dx in range(-r, r + 1):
                        y, x = i + dy, j + dx
                        inside = 0 <= y < H and 0 <= x < W
                        out[bi, o, i, j] = float(inside and abs(d[bi, 0, y, x] - d[bi, 0, i, j]) < t)
                        o += 1
    return out


def naive_da_conv(x, masks, w, b):
    B, C, H, W = x.shape
    O, _, k, _ = w.shape
    r = k // 2
    y = np.zeros((B, O, H, W))
    for bi in range(B):
        for i in range(H):
            for j in range(W):
                acc = np.zeros(O)
                o = 0
                for dy in range(-r, r + 1):
                    for dx in range(-r, r + 1):
                        yy, xx = i + dy, j + dx
                        if 0 <= yy < H and 0 <= xx < W:
                            acc += masks[bi, o, i, j] * w[:, :, dy + r, dx + r] @ x[bi, :, yy, xx]
                        o += 1
                y[bi, :, i, j] = b + acc / (EPS + masks[bi, :, i, j].sum())
    return y


@pytest.mark.parametrize("hw", [(7, 11), (33, 47)])
@pytest.mark.parametrize("k", [3, 5])
def test_depth_adaptive_matches_formula(hw, k):
    rng = np.random.default_rng(k)
    d = rng.random((2, 1, *hw)) * 0.1
    x = rng.normal(size=(2, 3, *hw))
    w = rng.normal(size=(4, 3, k, k))
    b = rng.normal(size=4)
    ref_m = naive_da_masks(d, k, 0.03)
    masks = depth_adaptive_masks(torch.from_numpy(d), k, 0.03)
    np.testing.assert_array_equal(masks.numpy(), ref_m)
    y = depth_adaptive_conv2d(torch.from_numpy(x), masks, torch.from_numpy(w), torch.from_numpy(b))
    np.testing.assert_allclose(y.numpy(), naive_da_conv(x, ref_m, w, b), atol=1e-5, rtol=1e-5)


def test_depth_adaptive_separates_a_depth_edge():
    d = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
    d[..., 4:] = 1.0  # an edge between columns 3 and 4
    x = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
    x[..., 4:] = 100.0
    conv = DepthAdaptiveConv2d(1, 1, 3).double()
    with torch.no_grad():
        conv.weight.fill_(1.0)
        conv.bias.zero_()
    y = conv(x, depth_adaptive_masks(d, 3, 0.5))
    assert torch.allclose(y[..., :4], torch.zeros(1, dtype=y.dtype))
    assert torch.allclose(y[..., 4:], torch.full((1,), 100.0, dtype=y.dtype), atol=1e-3)


def test_depth_adaptive_gradcheck():
    x = torch.randn(1, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    w = torch.randn(3, 2, 3, 3, dtype=torch.float64, requires_grad=True)
    masks = depth_adaptive_masks(torch.rand(1, 1, 5, 6, dtype=torch.float64), 3, 0.5)
    assert torch.autograd.gradcheck(lambda x, w: depth_adaptive_conv2d(x, masks, w), (x, w))


def naive_jbf(d, rgb, win, ss, sr):
    B, _, H, W = d.shape
    r = win // 2
    out = np.zeros_like(d)
    for bi in range(B):
        for i in range(H):
            for j in range(W):
                num = den = 0.0
                for y in range(max(0, i - r), min(H, i + r + 1)):
                    for x in range(max(0, j - r), min(W, j + r + 1)):
                        if d[bi, 0, y, x] <= 0:
                            continue
                        wgt = np.exp(-((y - i) ** 2 + (x - j) ** 2) / (2 * ss**2)) * np.exp(
                            -np.sum((rgb[bi, :, y, x] - rgb[bi, :, i, j]) ** 2) / (2 * sr**2))
                        num += wgt * d[bi, 0, y, x]
                        den += wgt
                out[bi, 0, i, j] = num / den if den > 0 else 0.0
    return out


@pytest.mark.parametrize("hw", [(7, 11), (33, 47)])
@pytest.mark.parametrize("window", [3, 9])
def test_joint_bilateral_matches_formula(hw, window):
    rng = np.random.default_rng(window)
    d = rng.random((1, 1, *hw)) * 3 + 0.5
    d[rng.random(d.shape) < 0.3] = 0
    rgb = rng.integers(0, 30, size=(1, 3, *hw)).astype(np.float64)
    ref = naive_jbf(d, rgb, window, 7.0, 5.0)
    out = joint_bilateral_filter(torch.from_numpy(d), torch.from_numpy(rgb), window)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-6, rtol=1e-5)


def test_joint_bilateral_keeps_constant_depth_and_colour_edges():
    d = torch.full((1, 1, 20, 20), 2.0)
    rgb = torch.zeros(1, 3, 20, 20)
    assert torch.allclose(JointBilateralFilter()(d, rgb), d)
    d[..., 10:] = 4.0
    rgb[..., 10:] = 200.0  # the colour edge coincides with the depth edge
    out = joint_bilateral_filter(d, rgb)
    assert torch.allclose(out, d, atol=1e-6)


def test_joint_bilateral_isolated_hole_stays_zero():
    d = torch.zeros(1, 1, 12, 12)
    out = joint_bilateral_filter(d, torch.zeros(1, 3, 12, 12))
    assert (out == 0).all()


def test_joint_bilateral_gradcheck():
    d = (torch.rand(1, 1, 6, 7, dtype=torch.float64) + 0.5).requires_grad_()
    rgb = torch.rand(1, 3, 6, 7, dtype=torch.float64) * 10
    assert torch.autograd.gradcheck(lambda d: joint_bilateral_filter(d, rgb, 3), (d,))


@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (31, 17)])
def test_operator_modules_at_odd_sizes(hw):
    x = torch.randn(2, 3, *hw)
    y, m = RegionAdaptiveConv2d(3, 5, 7, stride=2)(x, torch.ones(2, 1, *hw))
    assert y.shape == (2, 5, (hw[0] + 1) // 2, (hw[1] + 1) // 2) and m.shape == (2, 1, *y.shape[-2:])
    masks = depth_adaptive_masks(torch.rand(2, 1, *hw))
    assert DepthAdaptiveConv2d(3, 4)(x, masks).shape == (2, 4, *hw)
    assert JointBilateralFilter()(torch.rand(2, 1, *hw) + 1, torch.rand(2, 3, *hw)).shape == (2, 1, *hw)


def _jbu_reference(rgb_hr, depth_lr, s, grid="corner", radius=2, ss=0.5, sr=50.0):
    """Joint bilateral upsampling written pixel by pixel from its formula."""
    h, w = depth_lr.shape
    out = np.zeros((h * s, w * s))
    rgb = rgb_hr.astype(np.float64)
    off = s // 2 if grid == "center" else 0
    lr = (lambda Y: (Y + 0.5) / s - 0.5) if grid == "center" else (lambda Y: Y / s)
    for Y in range(h * s):
        for X in range(w * s):
            num = den = 0.0
            for dy in range(-radius + 1, radius + 1):
                for dx in range(-radius + 1, radius + 1):
                    qy, qx = min(max(Y // s + dy, 0), h - 1), min(max(X // s + dx, 0), w - 1)
                    if depth_lr[qy, qx] <= 0:
                        continue
                    c = rgb[min(qy * s + off, h * s - 1), min(qx * s + off, w * s - 1)] - rgb[Y, X]
                    wgt = np.exp(-((qy - lr(Y)) ** 2 + (qx - lr(X)) ** 2) / (2 * ss**2) - (c @ c) / (2 * sr**2))
                    num += wgt * depth_lr[qy, qx]
                    den += wgt
            if den > 1e-12:
                out[Y, X] = num / den
            elif grid == "center":
                out[Y, X] = depth_lr[Y // s, X // s]
            else:
                out[Y, X] = depth_lr[min((Y + s // 2) // s, h - 1), min((X + s // 2) // s, w - 1)]
    return out


@pytest.mark.parametrize("grid", ["corner", "center"])
@pytest.mark.parametrize("scale,hw", [(2, (5, 7)), (4, (3, 4)), (2, (1, 1))])
def test_joint_bilateral_upsample_matches_formula(scale, hw, grid):
    from rgbd_repair.classical.upsampling import joint_bilateral_upsample

    rng = np.random.default_rng(scale)
    d = rng.uniform(0.5, 4.0, hw).astype(np.float32)
    d[rng.random(hw) < 0.2] = 0
    rgb = rng.integers(0, 256, (hw[0] * scale, hw[1] * scale, 3)).astype(np.uint8)
    out = joint_bilateral_upsample(rgb, d, scale, grid)
    assert out.shape == (hw[0] * scale, hw[1] * scale)
    np.testing.assert_allclose(out, _jbu_reference(rgb, d, scale, grid), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("grid", ["corner", "center"])
def test_joint_bilateral_upsample_torch_batches_and_checks_colour(grid):
    """The batched tensor form (the base of a ``joint_bilateral`` GuidedSR) gives each image of a
    batch what the NumPy baseline gives it alone, reads only the colour the output covers, and
    says what is wrong when the colour is smaller than the output."""
    from rgbd_repair.classical.upsampling import joint_bilateral_upsample
    from rgbd_repair.core.sampling import joint_bilateral_upsample_torch

    rng = np.random.default_rng(7)
    d = rng.uniform(0.5, 4.0, (2, 1, 5, 6)).astype(np.float32)
    d[rng.random(d.shape) < 0.2] = 0
    rgb = rng.integers(0, 256, (2, 3, 5 * 4 + 3, 6 * 4 + 1)).astype(np.float32)
    out = joint_bilateral_upsample_torch(torch.from_numpy(d), torch.from_numpy(rgb), 4, grid)
    assert out.shape == (2, 1, 20, 24)
    for b in range(2):
        one = joint_bilateral_upsample(rgb[b].transpose(1, 2, 0).astype(np.uint8), d[b, 0], 4, grid)
        np.testing.assert_allclose(out[b, 0].numpy(), one, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="smaller than the output"):
        joint_bilateral_upsample_torch(torch.from_numpy(d), torch.from_numpy(rgb[..., :19, :]), 4, grid)


def _jbu_taps_reference(rgb_hr, depth_lr, s, grid="corner", radius=2, ss=0.5, sr=50.0):
    """The taps of joint bilateral upsampling pixel by pixel: (values, weights normalised)."""
    h, w = depth_lr.shape
    taps = [(dy, dx) for dy in range(-radius + 1, radius + 1) for dx in range(-radius + 1, radius + 1)]
    vals, wts = np.zeros((len(taps), h * s, w * s)), np.zeros((len(taps), h * s, w * s))
    rgb = rgb_hr.astype(np.float64)
    off = s // 2 if grid == "center" else 0
    lr = (lambda Y: (Y + 0.5) / s - 0.5) if grid == "center" else (lambda Y: Y / s)
    for Y in range(h * s):
        for X in range(w * s):
            for t, (dy, dx) in enumerate(taps):
                qy, qx = min(max(Y // s + dy, 0), h - 1), min(max(X // s + dx, 0), w - 1)
                vals[t, Y, X] = depth_lr[qy, qx]
                if depth_lr[qy, qx] > 0:
                    c = rgb[min(qy * s + off, h * s - 1), min(qx * s + off, w * s - 1)] - rgb[Y, X]
                    wts[t, Y, X] = np.exp(-((qy - lr(Y)) ** 2 + (qx - lr(X)) ** 2) / (2 * ss**2) - (c @ c) / (2 * sr**2))
            den = wts[:, Y, X].sum()
            wts[:, Y, X] = wts[:, Y, X] / den if den > 1e-12 else 0.0
    return vals, np.where(wts >= 1e-8, wts, 0.0)


@pytest.mark.parametrize("grid", ["corner", "center"])
@pytest.mark.parametrize("scale,hw", [(2, (5, 7)), (3, (3, 4)), (4, (1, 2))])
def test_joint_bilateral_taps_match_formula_and_average_to_the_upsampling(scale, hw, grid):
    """The 16 taps (values and normalised weights) that joint bilateral upsampling averages,
    against the formula written pixel by pixel; their weighted sum is the upsampling wherever a
    weight is left (elsewhere the upsampling's nearest fallback), and weights sum to 1 or 0."""
    from rgbd_repair.core.sampling import joint_bilateral_taps, joint_bilateral_upsample_torch

    rng = np.random.default_rng(scale + 10)
    d = rng.uniform(0.5, 4.0, hw).astype(np.float32)
    d[rng.random(hw) < 0.2] = 0
    rgb = rng.integers(0, 256, (hw[0] * scale, hw[1] * scale, 3)).astype(np.float32)
    td, trgb = torch.from_numpy(d)[None, None], torch.from_numpy(rgb).permute(2, 0, 1)[None]
    v, wt = joint_bilateral_taps(td, trgb, scale, grid)
    assert v.shape == wt.shape == (1, 16, hw[0] * scale, hw[1] * scale)
    rv, rw = _jbu_taps_reference(rgb, d, scale, grid)
    np.testing.assert_array_equal(v[0].numpy(), rv.astype(np.float32))
    np.testing.assert_allclose(wt[0].numpy(), rw, rtol=1e-4, atol=1e-6)
    total = wt.sum(1)
    assert torch.all(((total - 1).abs() < 1e-5) | (total == 0))
    some = total[:, None] > 0
    up = joint_bilateral_upsample_torch(td, trgb, scale, grid)
    torch.testing.assert_close(((v * wt).sum(1, keepdim=True))[some], up[some], rtol=1e-5, atol=1e-5)
