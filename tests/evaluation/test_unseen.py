"""The unseen-frame yardstick: its hole geometries, regions, folds, border training samples and
the evaluation end to end on the generated stand-in dataset."""

import json

import numpy as np
import pytest

from rgbd_repair.core.errors import RgbdError
from rgbd_repair.data.augment import border_sample_holes, edge_crop
from rgbd_repair.data.holes import (
    HOLE_VARIANTS,
    VALIDATION_VARIANTS,
    HoleGenerator,
    border_touching_holes,
    edge_band,
    full_bands,
    large_holes,
    own_band_holes,
    own_border_bands,
    variant_holes,
)
from rgbd_repair.data.pairs import GuidedCompletionPairs
from rgbd_repair.data.sources import COMPLETION_FOLDS, fold_of
from rgbd_repair.evaluation.metrics import border_band, depth_edges, near
from rgbd_repair.evaluation.unseen import evaluate_unseen
from rgbd_repair.training.config import TrainConfig


def _sensor_holes(h=120, w=160, seed=0):
    rng = np.random.default_rng(seed)
    holes = np.zeros((h, w), bool)
    holes[:, :10] = True                                  # a registered Kinect's left band
    for _ in range(6):
        y, x = rng.integers(20, h - 20), rng.integers(20, w - 20)
        holes[y - 4 : y + 4, x - 6 : x + 6] = True
    return holes


def test_own_border_bands_finds_the_band_and_widens_it_inward():
    holes = _sensor_holes()
    assert own_border_bands(holes) == {2: 10}
    m = own_band_holes(holes, np.random.default_rng(0), 8, 20)
    cols = np.flatnonzero(m.all(0))
    assert cols.min() == 10 and 18 <= cols.max() + 1 <= 30   # starts where the sensor's band ends
    assert not m[:, 30:].any()
    # a frame without a band gets one against a random edge
    m = own_band_holes(np.zeros((60, 80), bool), np.random.default_rng(1), 8, 8)
    assert m.sum() in (8 * 80, 8 * 60)


def test_edge_band_and_border_touching_holes_reach_every_edge():
    assert edge_band((10, 20), 1, 2, 3).sum() == 3 * 20 and edge_band((10, 20), 1, 2, 3)[5:8].all()
    assert edge_band((10, 20), 3, 0, 4, (0.5, 1.0)).sum() == 4 * 5
    for seed in range(5):
        m = border_touching_holes((120, 160), np.random.default_rng(seed))
        assert m[0].any() and m[-1].any() and m[:, 0].any() and m[:, -1].any()


def test_variants_are_seeded_and_large_covers_30_to_70_percent():
    holes = _sensor_holes()
    for v in HOLE_VARIANTS:
        a = variant_holes(v, holes, np.random.default_rng(3))
        b = variant_holes(v, holes, np.random.default_rng(3))
        assert a.shape == holes.shape and a.dtype == bool and np.array_equal(a, b) and a.any()
    fr = [large_holes(holes, np.random.default_rng(s)).mean() for s in range(8)]
    assert min(fr) >= 0.25 and max(fr) <= 0.85
    assert variant_holes("border", holes, np.random.default_rng(0))[:, -1].any()
    with pytest.raises(ValueError, match="unknown hole variant"):
        variant_holes("everywhere", holes, np.random.default_rng(0))


def test_border_band_and_depth_edges():
    assert border_band((100, 120), 10).sum() == 100 * 120 - 80 * 100
    d = np.full((20, 30), 1.0, np.float32)
    d[:, 15:] = 3.0          # a wall against a corridor
    d[5, 5] = 0.0            # a missing pixel is no edge
    e = depth_edges(d)
    assert set(np.flatnonzero(e.any(0))) == {14, 15} and e[:, 14].all()
    d2 = d.copy()
    d2[:, 15:] = 1.02        # 2 cm: below the threshold
    assert not depth_edges(d2).any()
    z = near(e, 3)
    assert z[:, 11:19].all() and not z[:, :11].any() and not z[:, 19:].any()
    assert not near(np.zeros((4, 4), bool), 2).any()


def test_folds_cover_every_test_source_once():
    for s in ("tum_fr1_xyz", "sun3d", "redwood", "rgbdd", "realsense_d435", "nyuv2", "middlebury"):
        assert sum(s in v for v in COMPLETION_FOLDS.values()) == 1
    assert fold_of("tum_fr1_xyz") == "structured_light" and fold_of("realsense_d435") == "tof_stereo"
    with pytest.raises(RgbdError, match="no completion fold"):
        fold_of("scannet")


def _d435_stores(band_px: int):
    """Two synthetic 96x128 frames as a D435 FrameStore (a hole in each, and an invalid band of
    ``band_px`` columns along the left edge), and their hole maps as donors."""
    from rgbd_repair.data.sources import FrameStore

    class F:
        def __init__(self, seed):
            self.seed = seed

        def load(self):
            r = np.random.default_rng(self.seed)
            d = np.full((96, 128), 1.5, np.float32) + r.uniform(0, 0.5, (96, 128)).astype(np.float32)
            d[:, :band_px] = 0
            d[40:50, 60:80] = 0
            return r.integers(0, 255, (96, 128, 3), dtype=np.uint8), d

    stores = {"realsense_d435": FrameStore([F(0), F(1)])}
    return stores, [d <= 0 for d in stores["realsense_d435"].depth]


def test_border_samples_touch_the_real_edge_and_leave_plain_samples_unchanged():
    rng = np.random.default_rng(0)
    for _ in range(20):
        y, x = edge_crop(rng, 120, 160, 64)
        assert y in (0, 56) or x in (0, 96)
    ref = np.full((120, 160), 2.0, np.float32)
    ref[:, :6] = 0
    m = border_sample_holes(ref, np.random.default_rng(2))
    assert m.any() and (m[0].any() or m[-1].any() or m[:, 6].any() or m[:, -1].any())

    stores, donors = _d435_stores(band_px=8)
    plain = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, 64, grids={1: 1.0})
    border = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, 64, grids={1: 1.0}, border=1.0)
    never = GuidedCompletionPairs(stores, HoleGenerator(donors), donors, 64, grids={1: 1.0}, border=1e-9)
    differ = 0
    for n in range(6):
        a, b, c = plain.sample(n), border.sample(n), never.sample(n)
        assert all(np.array_equal(a[k].numpy(), c[k].numpy()) for k in a)   # an unused stream changes nothing
        differ += not np.array_equal(a["scored"].numpy(), b["scored"].numpy())
    assert differ >= 4


def test_full_bands_span_whole_edges_and_widen_inward_in_validation_and_training():
    shapes = set()
    for seed in range(30):
        m = full_bands((120, 160), np.random.default_rng(seed), 8, 20)
        bands = own_border_bands(m)
        assert 1 <= len(bands) <= 2 and all(8 <= k <= 20 for k in bands.values())
        assert len(bands) == 1 or ({0, 1} & set(bands) and {2, 3} & set(bands))  # one row band, one column band
        for edge, k in bands.items():   # the whole edge's length, ``k`` deep, nothing beyond
            line = {0: m[k - 1], 1: m[-k], 2: m[:, k - 1], 3: m[:, -k]}[edge]
            assert line.all()
        shapes.add(len(bands))
    assert shapes == {1, 2}
    # the validation geometry: the map's own bands and the full ones, widened inward (``bands``)
    holes = _sensor_holes()
    assert "full_bands" in VALIDATION_VARIANTS and "full_bands" not in HOLE_VARIANTS   # the yardstick's stay five
    v = variant_holes("full_bands", holes, np.random.default_rng(4))
    assert len(own_border_bands(v)) >= 2 and v[:, :18].all()      # the left band (10) widened by at least 8
    assert np.array_equal(v, variant_holes("full_bands", holes, np.random.default_rng(4)))
    # a border sample with full bands: they and the frame's own band, widened, whatever else it draws
    ref = np.full((120, 160), 2.0, np.float32)
    ref[:, :6] = 0
    fb = full_bands(ref.shape, np.random.default_rng(5), 8, 20)
    for seed in range(4):
        m = border_sample_holes(ref, np.random.default_rng(seed), 1, fb)
        assert (m >= fb).all() and m[:, 6:14].all()   # the own 6-column band widened by at least 8
    stores, donors = _d435_stores(band_px=8)
    make = lambda p: GuidedCompletionPairs(stores, HoleGenerator(donors), donors, 64, grids={1: 1.0},  # noqa: E731
                                           border=1.0, full_bands=p)
    plain, never, always = make(0.0), make(1e-9), make(1.0)
    differ = 0
    for n in range(6):
        a, b, c = plain.sample(n), never.sample(n), always.sample(n)
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)   # its own stream
        differ += not np.array_equal(a["scored"].numpy(), c["scored"].numpy())
    assert differ >= 4
    with pytest.raises(RgbdError, match="full_bands applies to border samples"):
        TrainConfig(task="completion", arch="completion_guided", full_bands=0.5).resolved()
    TrainConfig(task="completion", arch="completion_guided", border=0.5, full_bands=0.5,
                val_variants=["bands", "full_bands"]).resolved()


def test_colour_dropout_greys_the_colour_and_leaves_the_rest_of_the_sample():
    stores, donors = _d435_stores(band_px=0)
    make = lambda p: GuidedCompletionPairs(stores, HoleGenerator(donors), donors, 64, grids={1: 1.0},  # noqa: E731
                                           augment=True, colour_dropout=p)
    plain, always, half = make(0.0), make(1.0), make(0.5)
    greyed = 0
    for n in range(12):
        a, b, c = plain.sample(n), always.sample(n), half.sample(n)
        assert (b["rgb"] == 128).all() and not (a["rgb"] == 128).all()
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a if k != "rgb")  # its own stream
        grey = bool((c["rgb"] == 128).all())
        assert np.array_equal(c["rgb"].numpy(), (b if grey else a)["rgb"].numpy())
        greyed += grey
    assert 2 <= greyed <= 10
    with pytest.raises(RgbdError, match="colour_dropout is a probability"):
        TrainConfig(task="completion", arch="completion_guided", colour_dropout=1.5).resolved()


def test_evaluate_unseen_end_to_end(tiny_dataset, tmp_path, random_weights):
    out = tmp_path / "u"
    table = evaluate_unseen(tiny_dataset, out, ["realtime"], {"structured_light": str(random_weights / "completion.safetensors")},
                            ("tum_fr1_xyz",), ["protocol", "border", "large"], 2, ["nearest"], progress=False)
    res = json.loads((out / "results.json").read_text())
    assert set(res["results"]) == {"tum_fr1_xyz", "all sources"}
    cell = table["tum_fr1_xyz"]["all"]
    assert set(cell) == {"nearest", "opencv_telea", "realtime", "realtime_folds"}
    assert cell["opencv_telea"]["hidden"]["ratio_to_telea"] == pytest.approx(1.0)
    assert cell["nearest"]["hidden"]["rmse"] > 0 and "border" in cell["nearest"]
    assert res["seen"]["realtime"] and "tum_fr1_xyz" not in res["seen"]["realtime"]
    assert {"protocol", "border", "large"} <= set(table["tum_fr1_xyz"])
    text = (out / "results.md").read_text()
    assert "| tum_fr1_xyz |" in text and "depth_edge" in text
    assert (out / "per_frame.csv").read_text().count("\n") == 1 + 2 * 3 * 4  # frames x geometries x methods
    assert res["seen"]["realtime_folds"] == []
    with pytest.raises(RgbdError, match="no network for fold"):
        evaluate_unseen(tiny_dataset, tmp_path / "v", ["realtime"], {"tof_stereo": str(random_weights / "completion.safetensors")},
                        ("tum_fr1_xyz",), ["protocol"], 1, progress=False)


def test_sensor_jitter_scales_both_and_disturbs_only_the_measured_input():
    from rgbd_repair.data.augment import sensor_jitter

    rng = np.random.default_rng(0)
    target = rng.uniform(0.5, 4.0, (40, 50)).astype(np.float32)
    raw = np.where(rng.random((40, 50)) < 0.3, 0, target).astype(np.float32)
    same = sensor_jitter(raw, target, np.random.default_rng(1), p=0.0)
    assert same[0] is raw and same[1] is target
    for seed in range(10):
        r2, t2 = sensor_jitter(raw, target, np.random.default_rng(seed))
        k = t2 / target
        assert np.allclose(k, k.flat[0], rtol=1e-5) and 0.6 <= k.flat[0] <= 1.6   # the target only scaled
        assert np.array_equal(r2 > 0, raw > 0)                                     # holes stay holes
        dev = np.abs(r2[raw > 0] / k.flat[0] - raw[raw > 0]) / raw[raw > 0] ** 2
        assert dev.max() < 0.02                                                    # quantisation and noise ~ z^2
