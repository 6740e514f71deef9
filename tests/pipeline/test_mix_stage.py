"""The mixing stage in the Repairer: the mix the mixer gives its inputs, measured depth kept, the
mix's confidence and bound, max_error on it, mix=False the network alone, onnxruntime, a weight
folder and the command line."""

import json
import shutil

import numpy as np
import pytest
import torch

from rgbd_repair.classical.candidates import grid_upsample
from rgbd_repair.core.errors import RgbdError
from rgbd_repair.evaluation.unseen import evaluate_unseen
from rgbd_repair.nn.completion import GuidedCompletion
from rgbd_repair.nn.mixer import FillMixer
from rgbd_repair.pipeline.repairer import Repairer
from rgbd_repair.pipeline.stages import mixer_inputs
from rgbd_repair.training.config import TrainConfig
from rgbd_repair.training.loop import save_weights


def _mixer(seed=0):
    torch.manual_seed(seed)
    m = FillMixer()
    for p in m.parameters():  # a mixer away from its start, so that every candidate has a share
        p.data += 0.05 * torch.randn_like(p)
    return m.eval()


@pytest.fixture(scope="module")
def mix_folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("mix")
    torch.manual_seed(0)
    net = GuidedCompletion(widths=(8, 8, 8, 8, 8), mid_blocks=0, step=2, fill="nearest+propagation")
    save_weights(net, d / "completion.safetensors", TrainConfig(task="completion", arch="completion_guided",
                                                                model=net.config), 0, {})
    m = _mixer()
    save_weights(m, d / "mixer.safetensors", TrainConfig(task="mix", arch="mixer", networks=[{"weights": "x"}],
                                                         model=m.config), 0, {})
    return d


def test_repairer_mixes_the_network_fill_with_the_classical_ones(mix_folder, small_frame):
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    rep = Repairer.from_pretrained(mix_folder)
    assert rep.mix and rep.confidence and "mixer" in rep.modules
    alone = Repairer.from_pretrained(mix_folder, mix=False)
    assert not alone.mix and not alone.confidence
    net_fill = alone.complete(rgb, depth).depth
    res = rep.complete(rgb, depth)
    mixer = rep.modules["mixer"]
    inputs = mixer_inputs(depth, rgb, net_fill, mixer.step)
    with torch.no_grad():
        ref = mixer(*(torch.from_numpy(a) for a in inputs))[0].numpy()
    m = depth > 0
    np.testing.assert_allclose(res.depth[~m], ref[0][~m], rtol=1e-5, atol=1e-6)
    assert np.array_equal(res.depth[m], depth[m])  # measured depth kept
    np.testing.assert_allclose(res.error[~m], ref[1][~m], rtol=1e-5, atol=1e-7)
    assert (res.error[m] == 0).all() and (res.error_bound[m] == 0).all() and (res.error[~m] > 0).all()
    up = np.stack([grid_upsample(c, mixer.step, depth.shape) for c in inputs[3][0]])
    cands = np.concatenate([net_fill[None], up])
    assert not np.allclose(res.depth[~m], net_fill[~m])  # the mix moved the fills, within the candidates
    assert (res.depth[~m] >= cands.min(0)[~m] - 1e-5).all() and (res.depth[~m] <= cands.max(0)[~m] + 1e-5).all()
    full = rep.repair(rgb, depth)  # then the refiner; measured depth still kept
    assert np.array_equal(full.depth[m], depth[m]) and full.error is not None


def test_max_error_reads_the_mix_bound(mix_folder, small_frame):
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    res = Repairer.from_pretrained(mix_folder).complete(rgb, depth)
    bound = float(np.median(res.error_bound[depth == 0]))
    cut = Repairer.from_pretrained(mix_folder, max_error=bound).complete(rgb, depth)
    dropped = (depth == 0) & (res.error_bound > bound)
    assert dropped.any() and (cut.depth[dropped] == 0).all() and not cut.filled[dropped].any()
    assert np.array_equal(cut.depth[~dropped], res.depth[~dropped])
    assert Repairer.from_pretrained(mix_folder).with_max_error(bound).max_error == bound
    with pytest.raises(RgbdError, match="error head or a fill mixer"):
        Repairer.from_pretrained(mix_folder, mix=False, max_error=bound)
    with pytest.raises(RgbdError, match="mix=False"):
        Repairer.from_pretrained(mix_folder, fallback=True)


def test_mixer_exports_and_runs_in_onnxruntime(mix_folder, small_frame):
    rgb, depth = small_frame.rgb, small_frame.depth_raw
    a = Repairer.from_pretrained(mix_folder).complete(rgb, depth)
    b = Repairer.from_pretrained(mix_folder, backend="onnxruntime").complete(rgb, depth)
    assert np.abs(a.depth - b.depth).max() < 1e-4 and np.abs(a.error - b.error).max() < 1e-4


def test_cli_repairs_with_a_mixer_folder(mix_folder, frame_files, tmp_path):
    from rgbd_repair.cli.main import main
    from rgbd_repair.io.depth import read_depth

    rgb, depth = frame_files
    out = tmp_path / "out.png"
    assert main(["repair", "--rgb", str(rgb), "--depth", str(depth), "--weights", str(mix_folder),
                 "--out", str(out), "--save-confidence", str(tmp_path / "error.png"), "--quiet"]) == 0
    raw, fixed = read_depth(depth, "uint16_mm"), read_depth(out, "uint16_mm")
    assert np.array_equal(fixed[raw > 0], raw[raw > 0]) and (fixed > 0).mean() > (raw > 0).mean()
    assert (tmp_path / "error.png").is_file()


def test_the_yardstick_reports_the_mix_confidence(mix_folder, tiny_dataset, tmp_path):
    """A weight folder with a mixer has a confidence even where its settings leave it off: the
    yardstick reads it, as it reads an error head's."""
    folder = tmp_path / "w"
    shutil.copytree(mix_folder, folder)
    (folder / "settings.json").write_text(json.dumps({"confidence": False}))  # as the shipped default's
    assert not Repairer.from_pretrained(folder).confidence
    out = tmp_path / "u"
    evaluate_unseen(tiny_dataset, out, [str(folder)], None, ("tum_fr1_xyz",), ["protocol"], 1, ["nearest"],
                    progress=False)
    cal = json.loads((out / "results.json").read_text())["calibration"][str(folder)]["all sources"]
    assert 0.0 <= cal["kept_5cm"] <= cal["kept_20cm"] <= 1.0
    assert all(0.0 <= cal[k] <= 1.0 for k in cal if k.startswith("within") and cal[k] == cal[k])
    assert f"### confidence of {folder}" in (out / "results.md").read_text()
