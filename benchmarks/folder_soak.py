"""Folder mode over a few hundred generated frames: throughput per worker count and memory over time.

    python benchmarks/folder_soak.py [--frames 300] [--size 640x480] [--weights default] [--workers 1,2]
                                     [--command repair] [--json]

For each worker count it runs ``rgbd-repair <command> --rgb-dir ... --depth-dir ... --out-dir ...``
as a user would (a subprocess), samples the resident memory of that process and its workers every
0.25 s, and prints frames/s (the CLI's own summary) and the memory at 10 %, 50 % and 100 % of the
frames written. "Growth" is the memory at the end minus the memory once 10 % of the frames were
written (after warm-up): a leak shows as growth that scales with the number of frames.

Frames: the built-in rendered room (``rgbd_repair.data.synthetic.demo_frame``) with a different seed
(holes) and a horizontal shift per frame, written as colour PNG and 16-bit millimetre PNG into a
temporary folder that is removed afterwards. Do not run it beside a training job.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rgbd_repair.evaluation.bench import rss_mb
from rgbd_repair.io.depth import write_depth
from rgbd_repair.io.images import write_rgb
from rgbd_repair.data.synthetic import demo_frame


def _children(pid: int) -> list[int]:
    out = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            kids = (task / "children").read_text().split()
            out += [int(k) for k in kids]
    except OSError:
        pass
    return out


def _tree_rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` and all its descendants (MB)."""
    total, stack = 0.0, [pid]
    while stack:
        p = stack.pop()
        mb = rss_mb(p)
        if mb != mb:  # gone (NaN)
            continue
        total += mb
        stack += _children(p)
    return total


def make_frames(root: Path, n: int, w: int, h: int) -> tuple[Path, Path]:
    rgb_dir, depth_dir = root / "rgb", root / "depth"
    rgb_dir.mkdir()
    depth_dir.mkdir()
    base = [demo_frame(w, h, seed=s) for s in range(8)]
    for i in range(n):
        f = base[i % len(base)]
        shift = (i * 7) % w
        write_rgb(rgb_dir / f"{i:05d}.png", np.roll(f.rgb, shift, axis=1))
        write_depth(depth_dir / f"{i:05d}.png", np.roll(f.depth_raw, shift, axis=1), "uint16_mm")
    return rgb_dir, depth_dir


def soak(rgb_dir: Path, depth_dir: Path, out_dir: Path, n: int, workers: int, weights: str, command: str) -> dict:
    cmd = [sys.executable, "-m", "rgbd_repair.cli", command, "--rgb-dir", str(rgb_dir), "--depth-dir", str(depth_dir),
           "--out-dir", str(out_dir), "--weights", weights, "--workers", str(workers), "--quiet"]
    t0 = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    samples = []  # (seconds, frames written, MB)
    while proc.poll() is None:
        written = sum(1 for _ in out_dir.glob("*.png")) if out_dir.exists() else 0
        samples.append((time.time() - t0, written, _tree_rss_mb(proc.pid)))
        time.sleep(0.25)
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"folder run failed ({proc.returncode}): {err.strip()[-500:]}")
    m = re.search(r"\(([\d.]+) frames/s\)", out)
    fps = float(m.group(1)) if m else float("nan")
    live = [s for s in samples if s[2] > 0]

    def at(frac: float) -> float:
        for t, k, mb in live:
            if k >= frac * n:
                return mb
        return live[-1][2] if live else float("nan")

    return {"workers": workers, "frames": n, "frames_per_s": fps, "wall_s": time.time() - t0,
            "rss_mb_at_10pct": at(0.1), "rss_mb_at_50pct": at(0.5), "rss_mb_at_end": at(1.0),
            "rss_mb_max": max((s[2] for s in live), default=float("nan")),
            "growth_mb": at(1.0) - at(0.1), "samples": live}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--command", default="repair", choices=["repair", "complete", "refine"])
    ap.add_argument("--json", action="store_true", help="print every sample as JSON too")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        rgb_dir, depth_dir = make_frames(root, a.frames, w, h)
        for k in (int(v) for v in a.workers.split(",")):
            rows.append(soak(rgb_dir, depth_dir, root / f"out_{k}", a.frames, k, a.weights, a.command))
    print(f"folder soak: {a.command}, {a.frames} frames of {a.size}, weights {a.weights}\n")
    print("| workers | frames/s | RSS MB at 10% | at 50% | at end | max | growth MB |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['workers']} | {r['frames_per_s']:.2f} | {r['rss_mb_at_10pct']:.0f} | {r['rss_mb_at_50pct']:.0f} | "
              f"{r['rss_mb_at_end']:.0f} | {r['rss_mb_max']:.0f} | {r['growth_mb']:+.0f} |")
    if a.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
