"""Shared fixtures: small generated frames, a tiny generated dataset in index.csv form, and
randomly initialised weight files (test-only; never shipped), and one local Ray cluster for the
whole session (``ray start --head`` in its own process; each run joins it as its own job)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from rgbd_repair.data.synthetic import demo_frame

from .support import H, N, W, free_port, shared_data_or_skip  # noqa: F401


@pytest.fixture(scope="session")
def small_frame():
    """A rendered 96x72 room with sensor-like holes."""
    return demo_frame(96, 72)


@pytest.fixture()
def frame_files(tmp_path, small_frame):
    """The small frame written as a colour PNG and a 16-bit millimetre depth PNG."""
    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb

    rgb, depth = tmp_path / "rgb.png", tmp_path / "depth.png"
    write_rgb(rgb, small_frame.rgb)
    write_depth(depth, small_frame.depth_raw, "uint16_mm")
    return rgb, depth


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A generated stand-in for ../shared/data: 48 'nyuv2' train frames (8-bit filled depth),
    6 '7scenes_redkitchen' train frames (16-bit with holes), 4 'tum_fr1_xyz' test frames."""
    root = tmp_path_factory.mktemp("data")
    rows = ["source,split,frame,rgb,depth,depth_format,fx,fy,cx,cy,registered,holes"]
    rng = np.random.default_rng(0)
    for src, split, n, fmt in (("nyuv2", "train", 48, "uint8_nyu_10m"), ("7scenes_redkitchen", "train", 6, "uint16_mm"),
                               ("tum_fr1_xyz", "test", 4, "uint16_tum_5000")):
        (root / src / "rgb").mkdir(parents=True)
        (root / src / "depth").mkdir(parents=True)
        for i in range(n):
            f = demo_frame(96, 72, seed=i)
            shift = int(rng.integers(0, 20))
            rgb = np.roll(f.rgb, shift, axis=1)
            if fmt == "uint8_nyu_10m":
                d = np.clip(np.rint(np.roll(f.depth_true, shift, axis=1) * 25.5), 1, 255).astype(np.uint8)
            else:
                scale = 1000 if fmt == "uint16_mm" else 5000
                d = np.rint(np.roll(f.depth_raw, shift, axis=1) * scale).astype(np.uint16)
            cv2.imwrite(str(root / src / "rgb" / f"{i:04d}.png"), rgb[:, :, ::-1])
            cv2.imwrite(str(root / src / "depth" / f"{i:04d}.png"), d)
            rows.append(f"{src},{split},{i:04d},{src}/rgb/{i:04d}.png,{src}/depth/{i:04d}.png,{fmt},"
                        "52.5,52.5,47.5,35.5,yes,{}".format("no" if fmt == "uint8_nyu_10m" else "yes"))
    (root / "index.csv").write_text("\n".join(rows) + "\n")
    return root


def _save_random(path: Path, arch: str, args: dict, seed: int) -> None:
    from rgbd_repair.nn.factory import build_model
    from rgbd_repair.training.config import TrainConfig
    from rgbd_repair.training.loop import save_weights

    torch.manual_seed(seed)
    model = build_model(arch, **args)
    if arch == "completion":  # give batch norm plausible statistics
        with torch.no_grad():
            for m in model.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.running_var.fill_(0.05)
    cfg = TrainConfig(task="completion" if arch == "completion" else "sr", model=args)
    save_weights(model, path, cfg, 0, {})


@pytest.fixture(scope="session")
def random_weights(tmp_path_factory) -> Path:
    """A folder with randomly initialised completion and x4 super-resolution weights."""
    d = tmp_path_factory.mktemp("weights")
    _save_random(d / "completion.safetensors", "completion", {}, 0)
    _save_random(d / "sr_x4.safetensors", "sr", {"scale": 4}, 1)
    return d


@pytest.fixture()
def cli(capsys):
    """The command line's main() in this process (the same code without a second torch start-up)."""
    from rgbd_repair.cli.main import main

    def call(*args):
        capsys.readouterr()
        rc = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return rc, out, err
    return call


@pytest.fixture(scope="module")
def frames():
    """N rendered 64x48 frames (the same room, colour shifted a little), depth in metres with holes."""
    out = []
    for i in range(N):
        f = demo_frame(W, H, seed=i)
        out.append((np.roll(f.rgb, i, axis=1), np.roll(f.depth_raw, i, axis=1), f.intrinsics))
    return out


@pytest.fixture(scope="module")
def weights(random_weights):
    return random_weights


@pytest.fixture(scope="session")
def ray_head():
    """One real local Ray cluster for the session, as a user starts one: ``ray start --head --block``
    in a process of its own (killed with its process group at the end). Yields (address, pid)."""
    pytest.importorskip("ray", reason="the Ray tests need the ray extra: pip install 'rgbd-repair[ray]'")
    tmp = Path(tempfile.mkdtemp(prefix="rr-ray-"))  # short: Ray's socket paths must fit 107 characters
    port = free_port()
    log = tmp / "head.log"
    cmd = [str(Path(sys.executable).parent / "ray"), "start", "--head", "--block", f"--port={port}",
           "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={tmp}",
           f"--dashboard-agent-listen-port={free_port()}"]  # not the default port a local ray.init takes
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    with open(log, "w") as fh:
        head = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    try:
        t0 = time.time()
        while "Ray runtime started" not in log.read_text():
            if head.poll() is not None or time.time() - t0 > 120:
                pytest.fail(f"'ray start --head' did not start (exit {head.poll()}):\n{log.read_text()[-2000:]}")
            time.sleep(0.1)
        yield f"127.0.0.1:{port}", head.pid
    finally:
        try:
            os.killpg(head.pid, signal.SIGTERM)  # the head's processes end; 'ray start --block' may linger
            head.wait(5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        try:
            os.killpg(head.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        head.wait(30)
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture()
def ray_cluster(ray_head):
    """The session's cluster address for one test; a driver the test left connected is shut down after it."""
    import ray

    yield ray_head[0]
    if ray.is_initialized():
        ray.shutdown()
