"""What ships: each weight file names the config and step it came from, the run folders are lean,
and the wheel carries the weights and runs the demo in a fresh environment."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_each_shipped_file_names_the_config_and_step_it_came_from():
    """registry.json's ``source`` of every file: its config exists, its step is the step the
    file's own metadata records, and every config of its chain from scratch exists (each link
    starts from the link above, from scratch, by --resume, or from a committed file)."""
    from rgbd_repair.nn.weights import registry

    for name, ws in registry().items():
        for module, wf in ws.files.items():
            src, what = wf.source, f"{name}/{module}"
            assert src, f"{what}: no source in registry.json"
            assert (ROOT / src["config"]).is_file(), f"{what}: {src['config']} does not exist"
            assert src["config"].split("/")[1] in ("default", "realtime", "paper"), f"{what}: {src['config']}"
            chain = src["chain"]
            assert chain[-1]["config"] == src["config"] and chain[-1]["step"] == src["step"], what
            assert chain[0]["init"] is None, f"{what}: the chain must start from scratch"
            for link in chain:
                assert (ROOT / link["config"]).is_file(), f"{what}: {link['config']} does not exist"
                assert not link["config"].startswith("configs/experiments/"), f"{what}: {link['config']}"
                init = link["init"]
                if init and init.endswith(".safetensors"):
                    assert (ROOT / init).is_file(), f"{what}: init file {init} is not committed"


def test_the_step_in_each_file_is_the_step_its_source_names():
    from safetensors import safe_open

    from rgbd_repair.nn.weights import registry

    for name, ws in registry().items():
        for module, wf in ws.files.items():
            with safe_open(str(wf.path), "pt") as fh:
                step = int((fh.metadata() or {})["step"])
            assert step == wf.source["step"], f"{name}/{module}: file step {step}, registry {wf.source['step']}"


def test_configs_are_filed_by_weight_set():
    loose = sorted(p.name for p in (ROOT / "configs").glob("*.json"))
    assert not loose, f"configs outside configs/<set>/ or configs/experiments/: {loose}"
    for sub in ("default", "realtime", "paper", "experiments"):
        for p in (ROOT / "configs" / sub).glob("*.json"):
            json.loads(p.read_text())


def test_finished_runs_keep_no_checkpoint():
    """A run folder keeps its config and log; only a run still to be resumed (named in
    runs/RESUME, one a line) keeps its checkpoint.pt."""
    if not (ROOT / ".git").exists() or shutil.which("git") is None:
        pytest.skip("not a git checkout")
    tracked = subprocess.run(["git", "ls-files", "runs"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    resume_file = ROOT / "runs" / "RESUME"
    to_resume = set(resume_file.read_text().split()) if resume_file.is_file() else set()
    checkpoints = {str(Path(p).parent) for p in tracked if p.endswith("checkpoint.pt")}
    assert checkpoints <= to_resume, f"checkpoints of finished runs: {sorted(checkpoints - to_resume)}"


@pytest.mark.slow
def test_the_wheel_installs_and_runs_the_demo(tmp_path):
    """python -m build --wheel, installed (no dependencies: the venv sees this one's packages)
    into a fresh virtual environment; its rgbd-repair runs --version and the demo from there,
    not from the source tree."""
    pytest.importorskip("build")
    dist = tmp_path / "dist"
    had_build = (ROOT / "build").exists()
    try:
        subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist), str(ROOT)],
                       check=True, capture_output=True, cwd=tmp_path)
    finally:
        if not had_build:  # setuptools' scratch folder in the checkout (ignored by git)
            shutil.rmtree(ROOT / "build", ignore_errors=True)
    wheels = list(dist.glob("rgbd_repair-*.whl"))
    assert len(wheels) == 1
    import zipfile

    names = zipfile.ZipFile(wheels[0]).namelist()
    from rgbd_repair.nn.weights import registry

    for ws in registry().values():
        for wf in ws.files.values():
            assert f"rgbd_repair/weights/{wf.filename}" in names
    assert "rgbd_repair/weights/registry.json" in names
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=True).create(env_dir)
    py = env_dir / ("Scripts" if os.name == "nt" else "bin") / "python"
    # the new environment sees this one's packages (torch and the rest) after its own, so the
    # wheel's rgbd_repair comes first: a .pth file naming this environment's site-packages
    own = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                         capture_output=True, text=True, check=True).stdout.strip()
    seen = [p for p in sys.path if p.rstrip("/").endswith(("site-packages", "dist-packages")) and Path(p).is_dir()]
    (Path(own) / "_outer_env.pth").write_text("\n".join(seen) + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheels[0])], check=True,
                   cwd=tmp_path)
    exe = env_dir / ("Scripts" if os.name == "nt" else "bin") / "rgbd-repair"
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    where = subprocess.run([str(py), "-c", "import rgbd_repair; print(rgbd_repair.__file__)"], cwd=tmp_path,
                           env=clean, capture_output=True, text=True, check=True).stdout.strip()
    assert str(env_dir) in where, f"the venv imported {where}, not the installed wheel"
    version = subprocess.run([str(exe), "--version"], cwd=tmp_path, env=clean, capture_output=True, text=True, check=True)
    for name, ws in registry().items():
        assert f"{name} v{ws.version}" in version.stdout
    demo = subprocess.run([str(exe), "demo", "--out", str(tmp_path / "demo")], cwd=tmp_path, env=clean,
                          capture_output=True, text=True)
    assert demo.returncode == 0, demo.stderr
    assert any((tmp_path / "demo").iterdir())
