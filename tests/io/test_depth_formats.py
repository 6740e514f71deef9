"""Depth formats, round trips, validation messages, atomic writes, the dataset index."""

import csv
import os

import cv2
import numpy as np
import pytest

from rgbd_repair import io as rio
from rgbd_repair.core.errors import RgbdError
from tests.support import shared_data_or_skip

INTEGER_FORMATS = ["uint16_mm", "uint16_tum_5000", "uint16_scale4000", "uint16_scale10000_m65535", "uint8_nyu_10m",
                   "sunrgbd_png", "middlebury_disp8_dmin200"]


def _raw_for(fmt, rng, shape=(13, 17), realistic=False):
    f = rio.get_format(fmt)
    if realistic and f.bits == 16 and f.kind == "scale":
        # PGM byte-order detection assumes depth-like values (a sensor's range), not uniform noise
        return rng.integers(300, 20000, shape).astype(np.uint16)
    if f.kind == "middlebury":
        return rng.integers(0, 256, shape).astype(np.uint8)
    if f.kind == "sunrgbd":
        mm = rng.integers(0, 8192, shape).astype(np.uint32)
        return (((mm << 3) | (mm >> 13)) & 0xFFFF).astype(np.uint16)
    if f.bits == 8:
        return rng.integers(0, 256, shape).astype(np.uint8)
    top = 65534 if f.missing_65535 else 65535
    return rng.integers(0, top + 1, shape).astype(np.uint16)


@pytest.mark.parametrize("fmt", INTEGER_FORMATS)
@pytest.mark.parametrize("ext", [".png", ".pgm"])
def test_integer_formats_round_trip_bit_exactly(tmp_path, fmt, ext):
    if fmt == "sunrgbd_png" and ext == ".pgm":
        pytest.skip("SUN RGB-D's bit-rotated depth exists only as PNG")
    raw = _raw_for(fmt, np.random.default_rng(1), realistic=ext == ".pgm")
    src = tmp_path / f"in{ext}"
    rio.write_bytes_atomic(src, rio.images._encode_image(src, raw))
    depth = rio.read_depth(src, fmt, validate=False)
    assert depth.dtype == np.float32
    out = tmp_path / f"out{ext}"
    rio.write_depth(out, depth, fmt)
    np.testing.assert_array_equal(rio.read_depth_raw(out), raw)


def test_scale_semantics():
    assert rio.get_format("uint16_tum_5000").to_metres(np.array([5000], np.uint16))[0] == pytest.approx(1.0)
    assert rio.get_format("kinect_v2").to_metres(np.array([15000], np.uint16))[0] == pytest.approx(1.5)
    assert rio.get_format("realsense_l515").to_metres(np.array([4000], np.uint16))[0] == pytest.approx(1.0)
    assert rio.get_format("uint8_nyu_10m").to_metres(np.array([255], np.uint8))[0] == pytest.approx(10.0)
    assert rio.get_format("uint16_mm").to_metres(np.array([65535], np.uint16))[0] == 0
    assert rio.get_format("uint16_scale1000").to_metres(np.array([65535], np.uint16))[0] == pytest.approx(65.535)
    assert rio.get_format("uint16_scale1000_m65535").to_metres(np.array([65535], np.uint16))[0] == 0
    mb = rio.get_format("middlebury_disp8_dmin200")
    assert mb.to_metres(np.array([100], np.uint8))[0] == pytest.approx(3740 * 160 / 300 / 1000, rel=1e-6)
    assert mb.to_metres(np.array([0], np.uint8))[0] == 0


def test_pgm_byte_order_is_detected(tmp_path):
    mm = np.random.default_rng(2).integers(500, 5000, (9, 10)).astype(np.uint16)
    for order in (">u2", "<u2"):
        p = tmp_path / f"d{order[0] == '<'}.pgm"
        p.write_bytes(b"P5\n10 9\n65535\n" + mm.astype(order).tobytes())
        np.testing.assert_allclose(rio.read_depth(p, "uint16_mm"), mm / 1000.0, rtol=1e-6)


@pytest.mark.parametrize("ext", [".npy", ".pfm"])
def test_float_formats_round_trip(tmp_path, ext):
    d = (np.random.default_rng(3).random((7, 9)) * 4 + 0.5).astype(np.float32)
    d[0, 0] = 0
    p = tmp_path / f"d{ext}"
    rio.write_depth(p, d, "float_m")
    np.testing.assert_array_equal(rio.read_depth(p, "float_m"), d)


def test_every_index_format_is_accepted():
    for name in ["uint16_mm", "uint16_tum_5000", "uint8_nyu_10m", "middlebury_disp8_dmin200", "middlebury_disp8_dmin290"]:
        assert rio.get_format(name).name == name
    for preset in rio.PRESETS:
        rio.get_format(preset)


def test_unknown_format_names_the_choices():
    with pytest.raises(RgbdError, match="unknown depth format 'uint12'.*uint16_mm"):
        rio.get_format("uint12")


def _write_png(path, arr):
    cv2.imwrite(str(path), arr)
    return path


def test_8bit_file_read_as_millimetres_is_refused(tmp_path):
    p = _write_png(tmp_path / "d.png", np.full((4, 4), 100, np.uint8))
    with pytest.raises(RgbdError, match=r"d.png: holds 8-bit values but format uint16_mm expects 16-bit.*uint8_nyu_10m"):
        rio.read_depth(p, "uint16_mm")


def test_16bit_file_read_as_nyu_is_refused(tmp_path):
    p = _write_png(tmp_path / "d.png", np.full((4, 4), 1000, np.uint16))
    with pytest.raises(RgbdError, match="16-bit values but format uint8_nyu_10m expects 8-bit"):
        rio.read_depth(p, "uint8_nyu_10m")


def test_no_valid_pixel(tmp_path):
    p = _write_png(tmp_path / "d.png", np.zeros((4, 4), np.uint16))
    with pytest.raises(RgbdError, match="no valid depth pixel"):
        rio.read_depth(p, "uint16_mm")


def test_wrong_scale_suggests_the_right_one(tmp_path):
    p = _write_png(tmp_path / "d.png", np.full((4, 4), 10000, np.uint16))  # TUM: 2 m
    with pytest.raises(RgbdError, match="implausible.*uint16_tum_5000"):
        rio.read_depth(p, "uint16_scale100")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_nan_inf_negative_are_refused(tmp_path, bad):
    d = np.ones((4, 4), np.float32)
    d[1, 1] = bad
    p = tmp_path / "d.npy"
    np.save(p, d)
    with pytest.raises(RgbdError, match="NaN or infinite|negative"):
        rio.read_depth(p, "float_m")


def test_truncated_missing_and_non_image_files(tmp_path):
    good = _write_png(tmp_path / "good.png", np.full((40, 40), 1000, np.uint16))
    trunc = tmp_path / "trunc.png"
    trunc.write_bytes(good.read_bytes()[:60])
    with pytest.raises(RgbdError, match="trunc.png: not a readable image"):
        rio.read_depth(trunc, "uint16_mm")
    with pytest.raises(RgbdError, match="nope.png: no such file"):
        rio.read_depth(tmp_path / "nope.png", "uint16_mm")
    txt = tmp_path / "notes.png"
    txt.write_text("hello")
    with pytest.raises(RgbdError, match="not a readable image"):
        rio.read_rgb(txt)
    pgm = tmp_path / "t.pgm"
    pgm.write_bytes(b"P5\n10 10\n65535\n" + b"\0" * 20)
    with pytest.raises(RgbdError, match="truncated PGM"):
        rio.read_depth(pgm, "uint16_mm")


def test_rgb_channels(tmp_path):
    rgba = np.zeros((3, 4, 4), np.uint8)
    rgba[..., 2] = 255  # red in BGRA order
    rgba[..., 3] = 7
    cv2.imwrite(str(tmp_path / "a.png"), rgba)
    out = rio.read_rgb(tmp_path / "a.png")
    assert out.shape == (3, 4, 3) and (out[..., 0] == 255).all() and (out[..., 1:] == 0).all()
    cv2.imwrite(str(tmp_path / "g.png"), np.full((3, 4), 9, np.uint8))
    g = rio.read_rgb(tmp_path / "g.png")
    assert g.shape == (3, 4, 3) and (g == 9).all()


def test_check_pair_names_both_sizes():
    with pytest.raises(RgbdError, match="depth is 5x4 but colour c.png is 6x4"):
        rio.check_pair(np.zeros((4, 6, 3), np.uint8), np.zeros((4, 5), np.float32), "c.png", "d.png")


def test_writes_are_atomic(tmp_path, monkeypatch):
    target = tmp_path / "out.png"
    rio.write_depth(target, np.ones((4, 4), np.float32), "uint16_mm")
    before = target.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError):
        rio.write_depth(target, np.full((4, 4), 2.0, np.float32), "uint16_mm")
    assert target.read_bytes() == before  # the old file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.png"]  # no temporary left behind
    with pytest.raises(RgbdError, match="does not exist"):
        rio.write_depth(tmp_path / "no" / "x.png", np.ones((2, 2), np.float32), "uint16_mm")


def test_read_index_filters(tiny_dataset):
    frames = rio.read_index(tiny_dataset, source="nyuv2", split="train")
    assert len(frames) == 48 and all(f.split == "train" for f in frames)
    rgb, depth = frames[0].load()
    assert rgb.shape[:2] == depth.shape and depth.dtype == np.float32
    assert frames[0].K[0, 0] == pytest.approx(52.5)


@pytest.mark.data
def test_every_shared_source_reads_plausible_metres():
    data = shared_data_or_skip()
    with open(data / "index.csv") as fh:
        rows = list(csv.DictReader(fh))
    seen = {}
    for r in rows:
        seen.setdefault(r["source"], r)
    for src, r in seen.items():
        f = rio.read_index(data, source=src)[0]
        rgb, depth = f.load()
        valid = depth[depth > 0]
        assert rgb.shape[:2] == depth.shape, src
        assert 0.3 < np.median(valid) < 10.0, (src, np.median(valid))
        assert valid.max() < 20.0, src


def test_depth_stored_as_gray_with_alpha_reads_the_first_channel(tmp_path):
    disp = np.random.default_rng(4).integers(1, 200, (6, 7)).astype(np.uint8)
    bgra = np.dstack([disp, disp, disp, np.full_like(disp, 255)])  # as some Middlebury files are stored
    cv2.imwrite(str(tmp_path / "d.png"), bgra)
    np.testing.assert_array_equal(rio.read_depth_raw(tmp_path / "d.png"), disp)
    cv2.imwrite(str(tmp_path / "c.png"), np.dstack([disp, disp + 1, disp, disp]))
    with pytest.raises(RgbdError, match="different channels"):
        rio.read_depth_raw(tmp_path / "c.png")
