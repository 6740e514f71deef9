"""Every subcommand on every shipped weight set (and ONNX Runtime where a command offers it), and
every example of every ``--help``, of the README and of docs/USAGE.md run as written, on small
frames: what a new user runs first. Real frames where ../shared/data is there (a RealSense D435
frame cut to 160x120), rendered ones otherwise; recordings written with the real writers.

An example runs in a workspace holding every file the examples name (color.png, walk.db3,
rgbd_dataset_freiburg1_xyz/, ../shared/data ...). Only the length of a few is bounded, with flags
the command has: ``train`` takes ``--steps 1``, ``evaluate`` ``--limit 1``, ``adapt`` ``--steps 1``,
``bench`` ``--runs 1 --size 96x72``; an example that needs what a test cannot have (a Ray cluster
at ``HEAD:6379``, ``torchrun``, ``make``) is checked for its one-line answer or left out, by name.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import shlex
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from rgbd_repair.cli.main import build_parser
from rgbd_repair.core.geometry import Intrinsics
from rgbd_repair.data.synthetic import demo_frame
from rgbd_repair.io.depth import write_depth
from rgbd_repair.io.images import write_rgb
from tests.support import ROOT, SHARED_DATA, _tum_folder, run, write_ros_bag

WEIGHTS = ("default", "realtime", "paper")
BOUNDED = {"train": {"--steps": "1"}, "evaluate": {"--limit": "1"}, "adapt": {"--steps": "1"},
           "bench": {"--runs": "1", "--size": "96x72"}}
pytestmark = pytest.mark.slow


def _real_frame(h: int, w: int, seed: int = 0):
    """A real D435 test frame resized to h x w (nearest for depth) where the shared frames are here,
    else the rendered room; colour uint8, depth metres."""
    rows = []
    if (SHARED_DATA / "index.csv").is_file():
        rows = [r for r in csv.DictReader((SHARED_DATA / "index.csv").open())
                if r["source"] == "realsense_d435" and r["split"] == "test"]
    if not rows:
        f = demo_frame(w, h, seed=seed)
        return f.rgb, f.depth_raw
    r = rows[seed % len(rows)]
    rgb = cv2.cvtColor(cv2.imread(str(SHARED_DATA / r["rgb"])), cv2.COLOR_BGR2RGB)
    d = cv2.imread(str(SHARED_DATA / r["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    return (cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA),
            cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST))


def _smoke_dataset(root: Path) -> Path:
    """A stand-in for ../shared/data in index.csv form, big enough for the shipped recipes' crops:
    48 dense 'nyuv2' train frames and 2 test ones, 6 '7scenes_redkitchen' train frames with holes,
    2 'tum_fr1_xyz' test frames with holes, 2 'middlebury' test disparities; 320x256."""
    rows = ["source,split,frame,rgb,depth,depth_format,fx,fy,cx,cy,registered,holes"]
    h, w = 256, 320
    rooms = [demo_frame(w, h, seed=s) for s in range(3)]  # rendered once, shifted per frame
    for src, split, n, fmt in (("nyuv2", "train", 48, "uint8_nyu_10m"), ("nyuv2", "test", 2, "uint8_nyu_10m"),
                               ("7scenes_redkitchen", "train", 6, "uint16_mm"),
                               ("tum_fr1_xyz", "test", 2, "uint16_tum_5000"),
                               ("middlebury", "test", 2, "middlebury_disp8_dmin0")):
        (root / src / split / "rgb").mkdir(parents=True, exist_ok=True)
        (root / src / split / "depth").mkdir(parents=True, exist_ok=True)
        for i in range(n):
            room = rooms[i % len(rooms)]
            k = 7 * i + (3 if split == "test" else 0)
            f = dataclasses.replace(room, **{a: np.roll(getattr(room, a), k, axis=1)
                                             for a in ("rgb", "depth_true", "depth_raw")})
            rgb_p, d_p = f"{src}/{split}/rgb/{i:04d}.png", f"{src}/{split}/depth/{i:04d}.png"
            write_rgb(root / rgb_p, f.rgb)
            if fmt == "uint8_nyu_10m":
                cv2.imwrite(str(root / d_p), np.clip(np.rint(f.depth_true * 25.5), 1, 255).astype(np.uint8))
            elif fmt.startswith("middlebury"):  # disparity = f * B / Z on its own scale
                disp = np.clip(np.rint(3740.0 * 160.0 / 2 / (f.depth_true * 1000.0)), 1, 255).astype(np.uint8)
                cv2.imwrite(str(root / d_p), disp)
            else:
                write_depth(root / d_p, f.depth_raw, fmt)
            holes = "no" if fmt in ("uint8_nyu_10m",) or fmt.startswith("middlebury") else "yes"
            rows.append(f"{src},{split},{i:04d},{rgb_p},{d_p},{fmt},262.5,262.5,159.5,127.5,yes,{holes}")
    (root / "index.csv").write_text("\n".join(rows) + "\n")
    return root


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, frames):
    """ws/repo is the working folder; ws/shared/data the smoke dataset (the examples' ../shared/data)."""
    ws = tmp_path_factory.mktemp("ws")
    repo = ws / "repo"
    repo.mkdir()
    _smoke_dataset(ws / "shared" / "data")
    (repo / "configs").symlink_to(ROOT / "configs")
    rgb, depth = _real_frame(120, 160)
    write_rgb(repo / "color.png", rgb)
    write_depth(repo / "depth.png", depth, "uint16_mm")
    write_depth(repo / "repaired.png", np.where(depth > 0, depth, 1.0), "uint16_mm")
    cv2.imwrite(str(repo / "c.jpg"), rgb[:, :, ::-1])
    write_depth(repo / "d.png", depth, "realsense_l515")
    write_rgb(repo / "c.png", rgb)
    write_depth(repo / "every4th.png", depth[::4, ::4], "uint16_mm")
    big_rgb, big_depth = _real_frame(480, 640)
    write_rgb(repo / "color_640x480.png", big_rgb)
    write_depth(repo / "depth_160x120.png", cv2.resize(big_depth, (160, 120), interpolation=cv2.INTER_NEAREST),
                "uint16_mm")
    (repo / "cam.json").write_text(json.dumps({"fx": 150.0, "fy": 150.0, "cx": 79.5, "cy": 59.5}))
    for d in ("rgb", "depth"):
        (repo / d).mkdir()
    lines = []
    for i in range(8):  # a camera's folder: enough frames with their own holes for adapt
        r, dd = _real_frame(120, 160, seed=i)
        write_rgb(repo / "rgb" / f"{i:03d}.png", r)
        write_depth(repo / "depth" / f"{i:03d}.png", dd, "uint16_mm")
    (repo / "tum").mkdir()
    for i in range(3):
        r, dd = _real_frame(120, 160, seed=i)
        t = 1305031102.0 + i / 30
        write_rgb(repo / "tum" / f"{t:.6f}.png", r)
        write_depth(repo / "tum" / f"d{t:.6f}.png", dd, "uint16_tum_5000")
        lines.append(f"{t:.6f} tum/{t:.6f}.png {t:.6f} tum/d{t:.6f}.png")
    (repo / "assoc.txt").write_text("\n".join(lines) + "\n")
    _tum_folder(repo / "rgbd_dataset_freiburg1_xyz", frames)
    pytest.importorskip("rosbags", reason="the 'recordings' extra (rosbags) is not installed")
    write_ros_bag(repo / "run.mcap", frames, "mcap")
    big = [(r, dd, Intrinsics(150.0, 150.0, 63.5, 47.5, 128, 96)) for r, dd in (_real_frame(96, 128, s) for s in range(4))]
    write_ros_bag(repo / "walk.bag", big * 20, "ros1")  # 80 frames: adapt takes every 10th
    rs = pytest.importorskip("pyrealsense2", reason="the 'recordings' extra (pyrealsense2) is not installed")
    del rs
    from rgbd_repair.io.recordings.realsense import RealSenseWriter

    wr = RealSenseWriter(repo / "walk.db3", frames[0][2])
    for i, (r, dd, _) in enumerate(frames * 3):
        wr.write(r, dd, 10.0 + i / 30.0)
    wr.close()
    return repo


# ----------------------------------------------------------------------------- the matrix


def _matrix() -> list[tuple[str, str, str]]:
    """Each command on each set; ONNX Runtime where it runs the set's networks (the frame commands);
    bench with it and the others' remaining combinations are the --help examples'."""
    cases = []
    for w in WEIGHTS:
        for backend in ("torch", "onnxruntime"):
            for cmd in ("repair", "repair --scale 4"):
                cases.append((cmd, w, backend))
        for cmd in ("complete", "upsample", "refine", "demo", "evaluate", "repair --input", "adapt"):
            if not (w == "default" and cmd in ("complete", "upsample", "evaluate", "repair --input", "adapt")):
                cases.append((cmd, w, "torch"))  # default's: the README's and --help's examples
        if w != "default":  # default's are --help examples
            cases += [("export", w, "torch"), ("fuse", w, "torch")]
        if w == "paper":  # default's and realtime's (ONNX Runtime) are --help examples
            cases.append(("bench", w, "torch"))
    return cases + [("pointcloud", "", "")]  # formats and train: --help examples


def _argv(cmd: str, weights: str, backend: str, tmp: Path) -> list[list[str]]:
    wb = ["--weights", weights, "--backend", backend] if weights else []
    one = ["--rgb", "color.png", "--depth", "depth.png"]
    if cmd in ("repair", "complete", "refine"):
        extra = ["--save-confidence", str(tmp / "e.png")] if cmd != "refine" and weights == "default" else []
        return [[cmd, *one, "--out", str(tmp / "o.png"), *wb, "--quiet", *extra]]
    if cmd == "repair --scale 4":
        return [["repair", *one, "--scale", "4", "--out", str(tmp / "o.png"), *wb, "--quiet"]]
    if cmd == "upsample":
        return [["upsample", "--rgb", "color.png", "--depth", "every4th.png", "--scale", "4", "--lr-grid", "corner",
                 "--out", str(tmp / "o.png"), *wb, "--quiet"]]
    if cmd == "demo":
        return [["demo", "--out", str(tmp / "demo"), *wb]]
    if cmd == "bench":
        return [["bench", *wb, "--runs", "1", "--size", "96x72", "--json"]]
    if cmd == "evaluate":
        return [["evaluate", "--task", "completion", "--data", "../shared/data", "--source", "tum_fr1_xyz", "--limit",
                 "1", "--methods", "nearest,ours_complete_refine", *wb, "--out", str(tmp / "ev"), "--quiet"],
                ["evaluate", "--task", "sr", "--data", "../shared/data", "--source", "nyuv2", "--limit", "1",
                 "--methods", "bicubic,ours", *wb, "--out", str(tmp / "ev_sr"), "--quiet"]]
    if cmd == "export":
        return [["export", "--model", "cascade", "--weights", weights, "--out", str(tmp / "cascade.onnx")]]
    if cmd == "fuse":
        return [["fuse", "--input", "rgbd_dataset_freiburg1_xyz", "--out", str(tmp / "m.ply"), *wb, "--voxel", "0.02",
                 "--quiet"]]
    if cmd == "repair --input":
        return [["repair", "--input", "run.mcap", "--out", str(tmp / "r.mcap"), *wb, "--quiet"],
                ["repair", "--input", "rgbd_dataset_freiburg1_xyz", "--out", f"{tmp / 'pngs'}/", *wb, "--temporal",
                 "--quiet"]]  # the RealSense recording: the README's and --help's examples
    if cmd == "adapt":
        return [["adapt", "--rgb-dir", "rgb", "--depth-dir", "depth", "--weights", weights, "--steps", "1",
                 "--out", str(tmp / "mine"), "--quiet"]]
    if cmd == "pointcloud":
        return [["pointcloud", "--rgb", "color.png", "--depth", "repaired.png", "--intrinsics", "cam.json", "--out",
                 str(tmp / "c.ply")]]  # --mesh: the --help example
    if cmd == "formats":
        return [["formats"]]
    if cmd.startswith("train"):
        task = cmd.split()[1]
        cfg = "configs/paper/completion_default.json" if task == "completion" else "configs/paper/sr_x4_default.json"
        return [["train", task, "--data", "../shared/data", "--out", str(tmp / "run"), "--config", cfg, "--steps", "1",
                 "--quiet"]]
    raise AssertionError(cmd)


# what a weight set cannot do, and the line that says so
REFUSED = {("adapt", "paper"): "adapt fine-tunes a GuidedCompletion"}


@pytest.mark.parametrize("cmd,weights,backend", _matrix(), ids=lambda v: v or "-")
def test_every_command_on_every_weight_set(cmd, weights, backend, workspace, tmp_path):
    for argv in _argv(cmd, weights, backend, tmp_path):
        rc, out, err = run(*argv, cwd=workspace)
        refusal = REFUSED.get((cmd, weights))
        if refusal:  # what the set cannot do: one line saying so
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert rc == 2 and len(lines) == 1 and refusal in lines[0], err
            continue
        assert rc == 0, f"{' '.join(argv)}: exit {rc}\n{err[-2000:]}"
        assert "Traceback" not in err and "unexpected" not in err, err


# ----------------------------------------------------------------------------- the examples


def _fenced(path: Path) -> list[str]:
    """The ``rgbd-repair`` lines of the shell code blocks of a Markdown file."""
    lines, lang = [], None
    for ln in path.read_text().splitlines():
        if ln.startswith("```"):
            lang = None if lang is not None else (ln[3:].strip() or "text")
            continue
        if lang in ("bash", "sh", "shell", "console") and ln.strip().startswith("rgbd-repair "):
            lines.append(ln.strip())
    return lines


def _help_examples() -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    out = []
    for sp in sub.choices.values():
        for ln in (sp.epilog or "").splitlines():
            if ln.strip().startswith(("rgbd-repair ", "torchrun ")):
                out.append(ln.strip())
    return out


# what a test cannot have, and what the example must then answer (None: not run)
NOT_HERE = {"HEAD:6379": "no Ray cluster answered", "torchrun ": None, "COMMAND --help": None}


def _examples() -> list[tuple[str, str]]:
    seen, cases = set(), []
    for where, lines in (("help", _help_examples()), ("README.md", _fenced(ROOT / "README.md")),
                         ("docs/USAGE.md", _fenced(ROOT / "docs" / "USAGE.md"))):
        for ln in lines:
            key = " ".join(ln.split(" #", 1)[0].split())  # the same command, whatever its comment
            if key not in seen:
                seen.add(key)
                cases.append((where, ln))
    return cases


def _example_argv(line: str) -> list[str]:
    text = line.split(" #", 1)[0]
    text = re.sub(r"\[([^\]]*)\]", r"\1", text)  # an optional part: run it too
    argv = shlex.split(text)[1:]
    for flag, value in BOUNDED.get(argv[0] if argv else "", {}).items():
        if flag in argv:
            argv[argv.index(flag) + 1] = value
        else:
            argv += [flag, value]
    return argv


# in order, in one workspace: a line may read what an earlier one wrote
@pytest.mark.parametrize("where,line", _examples(), ids=lambda v: v[:80])
def test_every_documented_example_runs_as_written(where, line, workspace):
    for key, answer in NOT_HERE.items():
        if key in line:
            if answer is None:
                pytest.skip(f"{line!r} needs what a test has not ({key.strip()})")
            rc, _, err = run(*_example_argv(line), "--connect-timeout", "2", cwd=workspace)
            assert rc == 2 and answer in err and len(err.strip().splitlines()) == 1, err
            return
    argv = _example_argv(line)
    for flag in ("--out", "--out-dir"):  # a second run of the same line writes into a fresh place
        if flag in argv:
            target = workspace / argv[argv.index(flag) + 1]
            if target.is_dir() and flag == "--out" and argv[0] == "adapt":
                shutil.rmtree(target)
    rc, out, err = run(*argv, cwd=workspace)
    assert rc == 0, f"{where}: {line}\nexit {rc}\n{err[-2000:]}"
    assert "Traceback" not in err, err


def test_the_examples_are_found():
    assert len(_help_examples()) >= 30 and len(_fenced(ROOT / "README.md")) >= 10
    assert len(_fenced(ROOT / "docs" / "USAGE.md")) >= 10
