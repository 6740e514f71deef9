"""Training the fill mixer: its loss overfits a small batch, its pairs come from the networks
that serve each sample's source, and a run end to end on the generated stand-in dataset."""

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from rgbd_repair.core.errors import RgbdError
from rgbd_repair.nn.completion import GuidedCompletion
from rgbd_repair.nn.mixer import FillMixer
from rgbd_repair.training.config import TrainConfig
from rgbd_repair.training.loop import save_weights, train
from rgbd_repair.training.mixing import mixer_loss


def test_mixer_overfits_a_small_batch():
    """Three candidates of which each is right on its own third of the frame: the mix learns which."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    b, h, w, s = 4, 45, 45, 4  # the grid's last sample on the last pixel: a plane is interpolated exactly
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    target = (1 + torch.rand(b, 1, 1, 1, generator=g) + 0.01 * xs + 0.02 * ys).float()
    third = torch.zeros(b, 3, h, w)
    for k, cols in enumerate((slice(0, 15), slice(15, 30), slice(30, 45))):
        third[:, k, :, cols] = 1
    rgb = torch.rand(b, 3, h, w, generator=g) * 255
    rgb[:, 0] = third.argmax(1).float() * 80  # the colour says which candidate is right
    off = (1 - third) * 0.5 * torch.rand(b, 3, 1, 1, generator=g)  # each wrong candidate off by a constant
    fill = target + off[:, :1]
    classical = (target + off[:, 1:])[:, :, ::s, ::s]
    mask = (torch.rand(b, 1, 12, 12, generator=g) > 0.7).float()
    scored = 1 - F.interpolate(mask, scale_factor=s, mode="nearest")[:, :, :h, :w]
    batch = {"rgb": rgb[:, :, ::s, ::s], "mask": mask, "fill": fill, "classical": classical,
             "dist": torch.zeros(b, 1, 12, 12), "target": target, "scored": scored}
    mixer = FillMixer(widths=(16, 16), mid_blocks=1)
    opt = torch.optim.Adam(mixer.parameters(), 3e-3)
    x = [batch[k] for k in ("rgb", "mask", "fill", "classical", "dist")]

    def rmse(t):
        return float(torch.sqrt((((t - target) ** 2) * scored).sum() / scored.sum()))

    with torch.no_grad():
        start = mixer(*x)
    first, first_err = rmse(start[:, :1]), float(start[:, 1:2][scored > 0].mean())
    for _ in range(200):
        loss = mixer_loss(mixer, batch, choice_weight=0.05)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = mixer(*x)
    assert rmse(out[:, :1]) < 0.3 * first
    assert float(out[:, 1:2][scored > 0].mean()) < 0.3 * first_err  # the expected error follows the mix's down


def test_choice_loss_is_the_cross_entropy_against_the_candidates_errors_by_the_formula():
    """The choice term of mixer_loss against a by-hand reference: at each hidden grid pixel,
    -sum_k softmax(-|c_k - t| / (tau unit))_k log w_k, averaged over those pixels; with odd sizes."""
    from rgbd_repair.training.mixing import CHOICE_TAU

    torch.manual_seed(0)
    g = torch.Generator().manual_seed(2)
    b, h, w, s = 2, 37, 29, 4
    gh, gw = -(-h // s), -(-w // s)
    mixer = FillMixer(widths=(8, 8), mid_blocks=1)
    for p in mixer.parameters():
        p.data += 0.1 * torch.randn_like(p)
    mask = (torch.rand(b, 1, gh, gw, generator=g) > 0.5).float()
    batch = {"rgb": torch.rand(b, 3, gh, gw, generator=g) * 255, "mask": mask,
             "fill": 1 + torch.rand(b, 1, h, w, generator=g), "classical": 1 + torch.rand(b, 2, gh, gw, generator=g),
             "dist": torch.rand(b, 1, gh, gw, generator=g) * 20, "target": 1 + torch.rand(b, 1, h, w, generator=g),
             "scored": (torch.rand(b, 1, h, w, generator=g) > 0.3).float()}
    with torch.no_grad():
        extra = mixer_loss(mixer, batch, 0.7) - mixer_loss(mixer, batch, 0.0)
        x = [batch[k] for k in ("rgb", "mask", "fill", "classical", "dist")]
        weights, _, unit = (a.numpy() for a in mixer.grid_outputs(*x))
    c = np.concatenate([batch["fill"][:, :, ::s, ::s].numpy(), batch["classical"].numpy()], 1)
    t, sc = batch["target"][:, :, ::s, ::s].numpy(), batch["scored"][:, 0, ::s, ::s].numpy()
    total = count = 0.0
    for i in range(b):
        for y in range(gh):
            for x_ in range(gw):
                if sc[i, y, x_]:
                    e = -np.abs(c[i, :, y, x_] - t[i, 0, y, x_]) / (CHOICE_TAU * unit[i, 0, 0, 0])
                    q = np.exp(e - e.max()) / np.exp(e - e.max()).sum()
                    total += -(q * np.log(weights[i, :, y, x_])).sum()
                    count += 1
    assert float(extra) == pytest.approx(0.7 * total / count, rel=1e-4)


@pytest.fixture(scope="module")
def two_networks(tmp_path_factory):
    d = tmp_path_factory.mktemp("nets")
    paths = []
    for i, (step, fill) in enumerate(((2, "nearest+propagation"), (4, "nearest"))):
        torch.manual_seed(i)
        net = GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=0, step=step, fill=fill)
        p = d / f"net{i}.safetensors"
        save_weights(net, p, TrainConfig(task="completion", arch="completion_guided", model=net.config), 0, {})
        paths.append(str(p))
    return paths


def test_train_mixer_end_to_end(tiny_dataset, two_networks, tmp_path):
    torch.manual_seed(0)
    nets = [{"weights": two_networks[0], "share": 0.5, "name": "a"},
            {"weights": two_networks[1], "share": 0.5, "holdout": "structured_light", "name": "b"}]
    cfg = TrainConfig(task="mix", arch="mixer", networks=nets, data=str(tiny_dataset), out=str(tmp_path / "run"),
                      steps=3, batch=2, crop=32, lr=1e-3, val_every=3, ckpt_every=3, log_every=1, border=0.5,
                      augment=True, choice_weight=0.05, model={"widths": [8, 8, 8], "mid_blocks": 1, "start_logit": 8.0})
    res = train(cfg, progress=False)
    assert {"ratio_to_telea", "a_ratio_to_telea", "b_network_ratio", "b_oracle_ratio", "kept_5cm"} <= set(res)
    assert res["a_oracle_ratio"] <= res["a_ratio_to_telea"] + 1e-9
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "val"] == [0, 3]
    from rgbd_repair.nn.weights import load_module
    from rgbd_repair.pipeline.repairer import Repairer

    mixer = load_module(tmp_path / "run" / "best.safetensors")
    assert isinstance(mixer, FillMixer)
    res0 = [r for r in log if r["kind"] == "val"][0]  # untrained, logit 8: within 1 % of the network alone
    assert res0["a_ratio_to_telea"] == pytest.approx(res0["a_network_ratio"], rel=0.01)
    from rgbd_repair.nn.weights import load_module as lm

    rep = Repairer(lm(two_networks[0]), mixer=mixer)
    from rgbd_repair.data.synthetic import demo_frame

    f = demo_frame(96, 72)
    out = rep.repair(f.rgb, f.depth_raw)
    assert np.array_equal(out.depth[f.depth_raw > 0], f.depth_raw[f.depth_raw > 0])


def test_mix_config_errors(two_networks):
    with pytest.raises(RgbdError, match="networks"):
        TrainConfig(task="mix").resolved()
    with pytest.raises(RgbdError, match="task mix"):
        TrainConfig(task="completion", networks=[{"weights": "x"}]).resolved()
    with pytest.raises(RgbdError, match="choice_weight"):
        TrainConfig(task="completion", choice_weight=0.05).resolved()
    from rgbd_repair.training.mixing import mix_networks

    with pytest.raises(RgbdError, match="holdout"):
        mix_networks([{"weights": two_networks[0], "holdout": "lidar"}])
    with pytest.raises(RgbdError, match="entry"):
        mix_networks([{"file": two_networks[0]}])
