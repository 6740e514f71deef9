"""Every command's outputs on a fixed set of real frames and a real sequence, held by their sha256.

The hashes in ``golden_outputs.json`` were taken on the code before the package was laid out by
domain; a refactoring that changes any output byte fails here. They hold for the machine kind and
PyTorch build they were taken with (both recorded in the file): elsewhere floating-point kernels
may round differently, so the test skips there and says why. After a change that is meant to
change results, regenerate them with ``python tests/test_outputs_unchanged.py`` and say why in the
commit.
"""

from __future__ import annotations

import hashlib
import json
import platform
import shutil
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).with_name("golden_outputs.json")
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
pytestmark = [pytest.mark.data, pytest.mark.slow]


def _environment() -> dict:
    import torch

    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line
                break
    except OSError:
        pass
    simd = sorted(f for f in ("avx2", "avx512f", "avx512_bf16", "amx_tile", "fma") if f" {f}" in flags)
    return {"torch": torch.__version__, "machine": platform.machine(), "simd": simd}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tum_subset(root: Path, n: int = 4) -> Path:
    """The first n frames of the shared TUM sequence as a TUM folder (rgb/, depth/, lists, poses)."""
    src = DATA / "tum_fr1_xyz"
    out = root / "tum_subset"
    for kind in ("rgb", "depth"):
        (out / kind).mkdir(parents=True)
        names = sorted(p.name for p in (src / kind).iterdir())[:n]
        for name in names:
            shutil.copy(src / kind / name, out / kind / name)
        (out / f"{kind}.txt").write_text("".join(f"{Path(m).stem} {kind}/{m}\n" for m in names))
    shutil.copy(src / "groundtruth.txt", out / "groundtruth.txt")
    return out


def _row(source: str, i: int = 0) -> tuple[Path, Path]:
    import csv

    rows = [r for r in csv.DictReader((DATA / "index.csv").open()) if r["source"] == source and r["split"] == "test"]
    r = rows[i]
    return DATA / r["rgb"], DATA / r["depth"]


def compute(tmp: Path) -> dict[str, str]:
    """Runs each command in this process (rgbd_repair.cli.main) and hashes what it wrote."""
    import cv2
    import torch

    from tests.support import run as run_cli

    torch.set_num_threads(2)
    out: dict[str, str] = {}

    def run(name: str, *argv, files: list[Path]) -> None:
        rc, _, err = run_cli(*argv, *["--quiet"] * ("--quiet" not in argv and argv[0] in _QUIET))
        assert rc == 0, f"{name}: exit {rc}\n{err}"
        for f in files:
            if f.is_dir():
                for g in sorted(f.rglob("*")):
                    if g.is_file() and g.name != "rgbd-repair-manifest.jsonl":
                        out[f"{name}/{g.relative_to(f)}"] = _sha(g)
            else:
                out[f"{name}/{f.name}"] = _sha(f)

    tum_rgb, tum_depth = _row("tum_fr1_xyz")
    rs_rgb, rs_depth = _row("realsense_d435")
    nyu_rgb, nyu_depth = _row("nyuv2")
    t = tmp
    run("repair_default", "repair", "--rgb", tum_rgb, "--depth", tum_depth, "--camera", "tum", "--out", t / "a.png",
        "--save-mask", t / "a_mask.png", "--save-confidence", t / "a_err.npy", "--save-preview", t / "a_prev.png",
        files=[t / "a.png", t / "a_mask.png", t / "a_err.npy", t / "a_prev.png"])
    run("repair_default_max_error", "repair", "--rgb", rs_rgb, "--depth", rs_depth, "--camera", "realsense_d435",
        "--max-error", "0.05", "--out", t / "b.png", files=[t / "b.png"])
    run("repair_realtime_x2", "repair", "--rgb", rs_rgb, "--depth", rs_depth, "--weights", "realtime", "--scale", "2",
        "--out", t / "c.png", files=[t / "c.png"])
    run("complete_paper", "complete", "--rgb", nyu_rgb, "--depth", nyu_depth, "--camera", "nyu", "--weights", "paper",
        "--out", t / "d.png", "--out-format", "uint16_mm", files=[t / "d.png"])
    run("refine_realtime", "refine", "--rgb", tum_rgb, "--depth", tum_depth, "--camera", "tum", "--weights",
        "realtime", "--out", t / "e.npy", "--out-format", "float_m", files=[t / "e.npy"])
    d = cv2.imread(str(rs_depth), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(t / "lr_corner.png"), d[::4, ::4])
    cv2.imwrite(str(t / "lr_center.png"), cv2.resize(d, (160, 120), interpolation=cv2.INTER_NEAREST))
    run("upsample_default_corner", "upsample", "--rgb", rs_rgb, "--depth", t / "lr_corner.png", "--scale", "4",
        "--lr-grid", "corner", "--out", t / "f.png", files=[t / "f.png"])
    run("upsample_realtime_center", "upsample", "--rgb", rs_rgb, "--depth", t / "lr_center.png", "--scale", "4",
        "--weights", "realtime", "--out", t / "g.png", files=[t / "g.png"])
    (t / "rgb").mkdir()
    (t / "depth").mkdir()
    for i in range(2):
        r, dd = _row("realsense_d435", i)
        shutil.copy(r, t / "rgb" / f"{i:02d}{r.suffix}")
        shutil.copy(dd, t / "depth" / f"{i:02d}{dd.suffix}")
    run("folder_realtime", "repair", "--rgb-dir", t / "rgb", "--depth-dir", t / "depth", "--out-dir", t / "folder",
        "--weights", "realtime", "--save-mask", "1", files=[t / "folder"])
    run("pointcloud", "pointcloud", "--rgb", tum_rgb, "--depth", t / "a.png", "--camera", "tum", "--out", t / "a.ply",
        files=[t / "a.ply"])
    seq = _tum_subset(t)
    run("sequence_realtime", "repair", "--input", seq, "--weights", "realtime", "--no-temporal", "--out",
        f"{t / 'seq'}/", files=[t / "seq"])
    run("sequence_temporal", "repair", "--input", seq, "--temporal", "--out", f"{t / 'seq_t'}/", files=[t / "seq_t"])
    run("fuse_realtime", "fuse", "--input", seq, "--weights", "realtime", "--voxel", "0.02", "--no-temporal",
        "--fills", "together", "--out", t / "m.ply", files=[t / "m.ply", t / "m_cloud.ply"])
    # the default fusion of a sequence: temporal repair, fills apart from the measurements
    run("fuse_default", "fuse", "--input", seq, "--weights", "realtime", "--voxel", "0.02", "--out", t / "d.ply",
        files=[t / "d.ply", t / "d_cloud.ply"])
    run("fuse_default_bound", "fuse", "--input", seq, "--voxel", "0.02", "--out", t / "b.ply",
        files=[t / "b.ply", t / "b_cloud.ply"])  # default's fill mixer: the fills within fuse's default bound
    run("evaluate", "evaluate", "--task", "completion", "--data", DATA, "--source", "tum_fr1_xyz", "--limit", "2",
        "--methods", "nearest,opencv_telea,ours_complete", "--out", t / "ev", files=[t / "ev" / "per_frame.csv"])
    # the metric columns only: per_frame.csv also holds timings
    rows = (t / "ev" / "per_frame.csv").read_text().splitlines()
    head = rows[0].split(",")
    keep = [i for i, h in enumerate(head) if "ms" not in h and "time" not in h]
    text = "\n".join(",".join(r.split(",")[i] for i in keep) for r in rows)
    out["evaluate/per_frame.csv"] = hashlib.sha256(text.encode()).hexdigest()
    return out


_QUIET = {"repair", "complete", "refine", "upsample", "fuse", "evaluate"}


def test_outputs_bit_identical(tmp_path):
    if not (DATA / "index.csv").is_file():
        pytest.skip(f"shared RGB-D frames not found at {DATA} (data tests need ../shared/data)")
    golden = json.loads(GOLDEN.read_text())
    env = _environment()
    if golden["environment"] != env:
        pytest.skip(f"the hashes were taken on {golden['environment']}, this is {env}: floating-point kernels may "
                    "round differently; regenerate them on the code before a change to compare")
    got = compute(tmp_path)
    want = golden["hashes"]
    changed = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
    assert not changed, f"{len(changed)} of {len(want)} outputs changed: {changed}"


if __name__ == "__main__":  # regenerate
    import tempfile

    sys.path[:0] = [str(Path(__file__).resolve().parents[1] / "src"), str(Path(__file__).resolve().parents[1])]
    with tempfile.TemporaryDirectory() as d:
        hashes = compute(Path(d))
    GOLDEN.write_text(json.dumps({"environment": _environment(), "hashes": hashes}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} ({len(hashes)} outputs)")
