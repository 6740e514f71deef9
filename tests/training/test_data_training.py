"""Hole generator, sampling grid, training pairs, exact resume and two-process data parallelism."""

import json
import os
import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from safetensors.torch import load_file

from rgbd_repair.core.errors import RgbdError
from rgbd_repair.core.sampling import downsample, upsample
from rgbd_repair.data.holes import HoleGenerator, evaluation_holes, grow_hole_map, shadow_band_holes
from rgbd_repair.data.pairs import CompletionPairs, SRPairs
from rgbd_repair.data.sources import hole_bank, training_frames
from rgbd_repair.io.index import read_index
from rgbd_repair.training.config import TrainConfig, load_config
from rgbd_repair.training.loop import train


def test_grow_hole_map_grows_and_stays_in_frame():
    holes = np.zeros((64, 80), bool)
    holes[30:34, 40:44] = True
    rng = np.random.default_rng(0)
    grown = [grow_hole_map(holes, np.random.default_rng(0), dilations=n, max_shift_cells=0) for n in range(4)]
    sizes = [g.sum() for g in grown]
    assert all(g.shape == holes.shape for g in grown)
    assert sizes == sorted(sizes) and sizes[3] > sizes[0] >= holes.sum()
    assert evaluation_holes(holes, rng).shape == holes.shape


def test_hole_generator_is_seeded_and_bounded(small_frame):
    bank = [small_frame.depth_raw == 0]
    gen = HoleGenerator(bank)
    a = gen(small_frame.depth_true, small_frame.rgb, np.random.default_rng(5))
    b = gen(small_frame.depth_true, small_frame.rgb, np.random.default_rng(5))
    assert np.array_equal(a, b) and a.shape == small_frame.depth_true.shape
    for seed in range(20):
        m = gen(small_frame.depth_true, small_frame.rgb, np.random.default_rng(seed))
        assert 0.02 <= m.mean() <= 0.6 + 0.2  # the floor fallback may add a little past the cap


def test_shadow_bands_lie_on_the_far_side():
    d = np.full((10, 60), 3.0, np.float32)
    d[:, 20:40] = 1.0  # a near object in front of a far wall
    for seed in range(4):
        band = shadow_band_holes(d, np.random.default_rng(seed), width=5)
        assert band.sum() == 50 and (d[band] == 3.0).all()  # one 5-pixel band, on the wall only
        assert band[:, 40:45].all() or band[:, 15:20].all()


def test_sampling_grid_is_aligned():
    ramp = np.tile(np.arange(32, dtype=np.float32), (8, 1))
    lr = downsample(ramp, 4, "nearest")
    np.testing.assert_array_equal(lr[0], np.arange(0, 32, 4))
    up = upsample(lr, 4, "bilinear")
    np.testing.assert_allclose(up[:, :29], ramp[:, :29], atol=1e-4)  # exact up to the last sample
    for method in ("bilinear", "bicubic"):
        np.testing.assert_allclose(downsample(ramp, 4, method)[:, 2:-2], lr[:, 2:-2], atol=1e-3)  # away from the border
    holes = np.ones((8, 8), np.float32)
    holes[:4] = 0
    assert (downsample(holes, 2, "bilinear", depth=True)[:1] == 0).all()


def test_test_split_frames_cannot_enter_training(tiny_dataset):
    test_frames = read_index(tiny_dataset, split="test")
    with pytest.raises(RgbdError, match="outside the train split"):
        CompletionPairs(test_frames, HoleGenerator())
    with pytest.raises(RgbdError, match="outside the train split"):
        SRPairs(test_frames)
    train, val = training_frames(tiny_dataset)
    assert all(f.split == "train" for f in train + val) and not set(f.key for f in train) & set(f.key for f in val)


def test_pairs_are_deterministic(tiny_dataset):
    train, _ = training_frames(tiny_dataset)
    pairs = CompletionPairs(train, HoleGenerator(hole_bank(tiny_dataset)), (48, 64), seed=3)
    a, b = pairs.sample(7), pairs.sample(7)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert a["depth"].shape == (1, 48, 64) and ((a["depth"] > 0) == (a["mask"] > 0)).all()
    assert torch.equal(a["depth"][a["mask"] > 0], a["target"][a["mask"] > 0])
    sr = SRPairs(train, 4, (32, 48), seed=3).sample(2)
    assert sr["lr"].shape == (4, 8, 12) and sr["hr"].shape == (4, 32, 48)


def _cfg(data, out, **kw):
    base = dict(data=str(data), out=str(out), steps=4, crop=32, batch=2, val_every=2, val_frames=2, ckpt_every=1,
                log_every=1, threads=1)
    base.update(kw)
    return load_config(None, **base)


@pytest.mark.parametrize("task,arch,extra", [("completion", "", {}), ("completion", "", {"ema": 0.5}),
                                             ("completion", "completion_guided", {"ema": 0.5, "grids": {"1": 0.5, "4": 0.5}, "augment": True}),
                                             ("sr", "", {}), ("sr", "sr_fast", {}), ("sr", "sr_guided", {"ema": 0.5, "crop": 8})])
def test_resume_continues_exactly(tiny_dataset, tmp_path, task, arch, extra):
    full = train(_cfg(tiny_dataset, tmp_path / "a", task=task, arch=arch, **extra), progress=False)
    train(_cfg(tiny_dataset, tmp_path / "b", task=task, arch=arch, steps=2, **extra), progress=False)
    train(_cfg(tiny_dataset, tmp_path / "b", task=task, arch=arch, **extra), resume=True, progress=False)
    ca = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    cb = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    for key in ("model", "ema") if extra.get("ema") else ("model",):
        a, b = ca[key], cb[key]
        assert all(torch.equal(a[k], b[k]) for k in a)
    if extra.get("ema"):  # the saved weights are the average, not the last step's
        saved = load_file(str(tmp_path / "b" / "final.safetensors"))
        assert all(torch.equal(v, cb["ema"]["module." + k]) for k, v in saved.items())
        assert any(not torch.equal(v, cb["model"][k]) for k, v in saved.items())
    rows = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if r["kind"] == "train"] == [1, 2, 3, 4]
    assert (tmp_path / "b" / "best.safetensors").exists() and (tmp_path / "b" / "config.json").exists()
    assert full, "validation metrics are returned"
    with pytest.raises(RgbdError, match="already holds a run"):
        train(_cfg(tiny_dataset, tmp_path / "a", task=task, arch=arch), progress=False)
    with pytest.raises(RgbdError, match="does not do completion"):
        _cfg(tiny_dataset, tmp_path / "c", task="completion", arch="sr_fast")
    with pytest.raises(RgbdError, match="grids .* are for completion_guided"):
        _cfg(tiny_dataset, tmp_path / "c", task="sr", grids={"2": 1.0})
    with pytest.raises(RgbdError, match="augment is for completion_guided"):
        _cfg(tiny_dataset, tmp_path / "c", task="sr", augment=True)


def _ddp_worker(rank, world, port, data, out):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from rgbd_repair.training.loop import train as run

    result = run(_cfg(data, out, task="completion", steps=3, batch=4, val_every=100), progress=False, return_model=True)
    torch.save(dict(result.named_parameters()), os.path.join(out, f"rank{rank}.pt"))
    torch.distributed.destroy_process_group()


def test_two_process_data_parallel_weights_stay_identical(tiny_dataset, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "ddp"
    out.mkdir()
    mp.spawn(_ddp_worker, args=(2, port, str(tiny_dataset), str(out)), nprocs=2, join=True)
    a = torch.load(out / "rank0.pt")
    b = torch.load(out / "rank1.pt")
    # every learned parameter is identical (batch-norm running statistics are rank 0's, as
    # DistributedDataParallel broadcasts them from rank 0 before each forward; rank 0 saves)
    assert len(a) == 30 and all(torch.equal(a[k], b[k]) for k in a)
    start = torch.load(out / "checkpoint.pt", weights_only=False)
    assert start["step"] == 3


def test_guided_sr_pairs_point_sample_the_corner_grid_when_asked(tiny_dataset, monkeypatch):
    import rgbd_repair.data as data
    from rgbd_repair.data import pairs

    by_source, _ = data.guided_sr_frames(tiny_dataset)
    stores = {s: data.FrameStore(fs) for s, fs in by_source.items()}
    seen = []
    real = pairs.guided_sr_example
    monkeypatch.setattr(pairs, "guided_sr_example", lambda *a: seen.append(a[3:5]) or real(*a))
    mixed = [data.GuidedSRPairs(stores, crop=16, scales=(2, 4), scale_weights=(0.5, 0.5), seed=1).sample(n) for n in range(40)]
    mixed_ways, seen[:] = list(seen), []
    point = [data.GuidedSRPairs(stores, crop=16, scales=(2, 4), scale_weights=(0.5, 0.5), seed=1, corner_point=1.0).sample(n) for n in range(40)]
    assert {m for m, g in mixed_ways if g == "corner"} > {"nearest"}  # the default mix low-passes some
    assert all(m == "nearest" for m, g in seen if g == "corner") and any(g == "corner" for _, g in seen)
    for (m0, g0), (m1, g1), a, b in zip(mixed_ways, seen, mixed, point):
        assert g0 == g1 and torch.equal(a["target"], b["target"])  # the same frame, crop and grid
        if g0 == "center" or m0 == "nearest":
            assert m0 == m1 and torch.equal(a["x"], b["x"])
    with pytest.raises(RgbdError, match="corner_point is for sr_guided"):
        TrainConfig(task="sr", arch="sr_fast", corner_point=0.5).resolved()


def test_guided_sr_pairs_with_colour_jitter_change_only_the_colour(tiny_dataset, monkeypatch):
    """``jitter``: the colour of each sample as another camera could have taken it, drawn from
    its own stream, so the frame, crop, scale, grid and depth stay those of the plain sample;
    deterministic; ``augment`` in the training config turns it on for sr_guided."""
    import rgbd_repair.data as data
    from rgbd_repair.data import pairs

    by_source, _ = data.guided_sr_frames(tiny_dataset)
    stores = {s: data.FrameStore(fs) for s, fs in by_source.items()}
    kw = dict(crop=16, scales=(2, 4), scale_weights=(0.5, 0.5), seed=3)  # the bicubic base: depth ignores colour
    seen = []
    real = pairs.guided_sr_example
    monkeypatch.setattr(pairs, "guided_sr_example", lambda *a, **k: seen.append(a[0].copy()) or real(*a, **k))
    plain = [data.GuidedSRPairs(stores, **kw).sample(n) for n in range(8)]
    colour_plain, seen[:] = list(seen), []
    jit = [data.GuidedSRPairs(stores, jitter=True, **kw).sample(n) for n in range(8)]
    colour_jit, seen[:] = list(seen), []
    again = [data.GuidedSRPairs(stores, jitter=True, **kw).sample(n) for n in range(8)]
    changed = 0
    for a, b, c, ca, cb in zip(plain, jit, again, colour_plain, colour_jit):
        assert torch.equal(a["target"], b["target"]) and torch.equal(b["x"], c["x"])
        assert ca.shape == cb.shape and cb.dtype == np.float32 and 0 <= cb.min() and cb.max() <= 255
        changed += not np.allclose(ca.astype(np.float32), cb)
        m = (cb.shape[0] - 16) // 2  # the crop's margin (4 * scale), around what the sample keeps
        assert torch.equal(a["x"][3:], b["x"][3:]) and torch.allclose(
            b["x"][:3] * 255, torch.from_numpy(cb[m : m + 16, m : m + 16]).permute(2, 0, 1), atol=1e-3)
    assert changed == len(plain)  # every sample's colour was changed
    cfg = TrainConfig(task="sr", arch="sr_guided", augment=True).resolved()
    assert cfg.augment


def test_guided_sr_pairs_and_validation_on_one_grid(tiny_dataset):
    """A network for one pixel grid: every training sample and every validation frame on it,
    the rest of each sample (frame, crop, scale) as in the mix."""
    import rgbd_repair.data as data
    from rgbd_repair.training.validators import _GuidedValidator

    by_source, val = data.guided_sr_frames(tiny_dataset)
    stores = {s: data.FrameStore(fs) for s, fs in by_source.items()}
    kw = dict(scales=(2, 4), scale_weights=(0.5, 0.5))  # the tiny frames hold no x8 crop
    mixed = [data.GuidedSRPairs(stores, crop=16, seed=2, **kw).sample(n) for n in range(12)]
    corner = [data.GuidedSRPairs(stores, crop=16, seed=2, grid="corner", **kw).sample(n) for n in range(12)]
    assert all(torch.equal(a["target"], b["target"]) for a, b in zip(mixed, corner))
    # point-sampled corner grid: the nearest up-sampled channel holds the reference itself at
    # every s-th pixel (s in 2, 4: every 4th pixel is on both lattices), whatever the frame
    point = [data.GuidedSRPairs(stores, crop=16, seed=2, grid="corner", corner_point=1.0, **kw).sample(n) for n in range(12)]
    for b in point:
        near = (b["x"][4] * 0.1 + 1.0) * b["mu"][0]
        ref = b["target"][0]
        on = ref[::4, ::4] > 0
        assert on.any() and torch.allclose(near[::4, ::4][on], ref[::4, ::4][on], rtol=1e-4)
    with pytest.raises(RgbdError, match="grid must be both, center or corner"):
        data.GuidedSRPairs(stores, crop=16, grid="edge")
    def nearest_is_reference(v):  # (on the corner grid, every 4th pixel of the reference)
        out = []
        for _, x, mu, ref, _ in v.items:
            near = ((x[0, 4] * 0.1 + 1.0) * mu[0, 0]).numpy()[::4, ::4]
            on = ref[::4, ::4] > 0
            out.append(bool(np.allclose(near[on], ref[::4, ::4][on], rtol=1e-4)))
        return out

    assert all(nearest_is_reference(_GuidedValidator(val, 4, "corner")))
    assert not any(nearest_is_reference(_GuidedValidator(val, 4, "center")))
    assert nearest_is_reference(_GuidedValidator(val, 4)) == [i % 2 == 1 for i in range(len(val))]
    with pytest.raises(RgbdError, match="sr_grid is for sr_guided"):
        TrainConfig(task="sr", arch="sr_fast", sr_grid="corner").resolved()
    with pytest.raises(RgbdError, match="sr_grid must be"):
        TrainConfig(task="sr", arch="sr_guided", sr_grid="middle").resolved()


def test_init_from_a_smaller_network_starts_where_the_file_left_off(tmp_path):
    """Warm start with added residual blocks: the new ones start at zero, so the bigger network
    computes exactly what the file's did; a file of another shape or architecture is refused."""
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.training.config import init_from
    from rgbd_repair.training.loop import save_weights

    torch.manual_seed(0)
    small = build_model("completion_guided", widths=[8, 8, 8, 8, 8], mid_blocks=1).eval()
    torch.nn.init.normal_(small.out.weight, std=0.1)  # a trained-looking last layer (it starts at zero)
    path = tmp_path / "small.safetensors"
    save_weights(small, path, TrainConfig(arch="completion_guided", model={"widths": [8] * 5, "mid_blocks": 1}), 1, {})
    big = build_model("completion_guided", widths=[8, 8, 8, 8, 8], mid_blocks=3).eval()
    zeroed = init_from(big, "completion_guided", path)
    assert sorted(zeroed) == ["mid.1.bias", "mid.1.weight", "mid.2.bias", "mid.2.weight"]
    d = torch.rand(1, 1, 35, 47) * 3
    m = (torch.rand(1, 1, 35, 47) > 0.3).float()
    rgb, base = torch.rand(1, 3, 35, 47) * 255, torch.rand(1, 1, 35, 47) + 1
    with torch.no_grad():
        assert torch.equal(small(d * m, m, rgb, base), big(d * m, m, rgb, base))
    with pytest.raises(RgbdError, match="do not fit"):
        init_from(build_model("completion_guided", widths=[8, 8, 8, 8, 16], mid_blocks=1), "completion_guided", path)
    with pytest.raises(RgbdError, match="not sr_guided"):
        init_from(build_model("sr_guided"), "sr_guided", path)


def test_masked_loss_is_the_per_sample_rmse_of_the_evaluation():
    from rgbd_repair.training.losses import masked_loss

    g = torch.Generator().manual_seed(3)
    diff = torch.randn(3, 1, 9, 7, generator=g, dtype=torch.float64)
    w = (torch.rand(3, 1, 9, 7, generator=g) < 0.4).double()
    w[2] = 0  # a sample without scored pixels counts for nothing
    ref = np.mean([np.sqrt(np.mean(diff[i][w[i] > 0].numpy() ** 2)) for i in range(2)])
    assert abs(masked_loss(diff, w, "rmse").item() - ref) < 1e-6
    sel = diff[w > 0]
    assert abs(masked_loss(diff, w, "l1").item() - sel.abs().mean().item()) < 1e-12
    assert abs(masked_loss(diff, w, "l2").item() - (sel**2).mean().item()) < 1e-12
    d = diff.clone().requires_grad_()
    masked_loss(d, w, "rmse").backward()
    assert torch.isfinite(d.grad).all() and (d.grad[w == 0] == 0).all()
    assert masked_loss(torch.zeros_like(diff), torch.zeros_like(w), "rmse").item() == 0.0
    with pytest.raises(RgbdError, match="loss_norm rmse is for"):
        TrainConfig(task="completion", arch="completion", loss_norm="rmse").resolved()
    with pytest.raises(RgbdError, match="unknown loss_norm"):
        TrainConfig(task="completion", loss_norm="huber").resolved()


def test_cli_resume_takes_the_runs_own_config_and_refuses_another_architecture(tiny_dataset, tmp_path):
    """`rgbd-repair train ... --resume` without --config goes on with the run's config.json (not the
    task's defaults); a config of another architecture is refused before anything is written."""
    from rgbd_repair.cli.main import main

    run = tmp_path / "run"
    cfg_path = tmp_path / "guided.json"
    cfg_path.write_text(json.dumps(dict(arch="completion_guided", steps=2, crop=32, batch=2, val_every=2,
                                        val_frames=2, ckpt_every=1, log_every=1, threads=1)))
    common = ["train", "completion", "--data", str(tiny_dataset), "--out", str(run), "--quiet"]
    assert main(common + ["--config", str(cfg_path)]) == 0
    assert main(common + ["--resume", "--steps", "3"]) == 0
    assert json.loads((run / "config.json").read_text())["arch"] == "completion_guided"
    assert torch.load(run / "checkpoint.pt", weights_only=False)["step"] == 3
    other = tmp_path / "paper.json"
    other.write_text(json.dumps(dict(arch="completion", steps=4)))
    before = (run / "config.json").read_text()
    assert main(common + ["--resume", "--config", str(other)]) == 2
    assert (run / "config.json").read_text() == before
