"""Frames per second of folder mode on Ray (``--engine ray``) against ``--workers 1`` and ``--workers 2``.

    python benchmarks/ray_throughput.py [--data ../shared/data] [--source tum_fr1_xyz] [--frames 40]
                                        [--weights realtime] [--json]

Each configuration runs ``rgbd-repair repair ... --quiet`` as a user would (a subprocess, a fresh
output folder): ``--workers 1`` (one process, all cores), ``--workers 2`` (two processes, the cores
shared) and ``--engine ray`` (an embedded local Ray started by the command, one actor per core).
Frames: ``--frames`` real frames of ``--source`` from ``index.csv`` through a TUM association file
(``--camera tum``), else the rendered room (``rgbd_repair.data.synthetic``) at 640x480.

Printed per configuration: the wall time of the whole command (start-up included) and its
frames/s, the steady rate (frames between the first and the last output file's modification time,
start-up and model loading excluded), the overhead per frame against ``--workers 2`` (the same two
one-thread processes without Ray), the fixed start-up cost (wall minus frames at the steady rate),
and the peak resident memory of each worker process (Ray: each actor; plus all of Ray's own
processes together). For Ray also the time a frame spends inside an actor (the manifest's ``ms``:
read, network, write, hash). The machine's matmul GFLOP/s (``rgbd_repair.evaluation.bench``) before and after:
read the table with it. Do not run it beside a training job (it says so if one runs).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rgbd_repair.pipeline.ray_engine import MANIFEST_NAME
from rgbd_repair.evaluation.bench import measure_peak_gflops, rss_mb


def training_running() -> bool:
    p = subprocess.run(["pgrep", "-f", "rgbd-repair train|rgbd_repair.cli train"], capture_output=True, text=True)
    return bool(p.stdout.strip())


def make_inputs(root: Path, data: Path, source: str, n: int) -> tuple[list[str], str]:
    """Command-line input arguments for n frames, and what they are."""
    index = data / "index.csv"
    if index.is_file():
        from rgbd_repair.io.index import read_index

        frames = [f for f in read_index(data, source=source)][:n]
        if len(frames) >= n:
            assoc = root / "associations.txt"
            assoc.write_text("".join(f"{f.frame} {Path(f.rgb_path).absolute()} {f.frame} {Path(f.depth_path).absolute()}\n"
                                     for f in frames))
            return ["--associations", str(assoc), "--depth-format", frames[0].depth_format], \
                f"{n} real frames of {source} (index.csv, {frames[0].depth_format})"
    from rgbd_repair.io.depth import write_depth
    from rgbd_repair.io.images import write_rgb
    from rgbd_repair.data.synthetic import demo_frame

    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    base = [demo_frame(640, 480, seed=s) for s in range(8)]
    for i in range(n):
        f = base[i % len(base)]
        write_rgb(root / "rgb" / f"{i:05d}.png", np.roll(f.rgb, 7 * i, axis=1))
        write_depth(root / "depth" / f"{i:05d}.png", np.roll(f.depth_raw, 7 * i, axis=1), "uint16_mm")
    return ["--rgb-dir", str(root / "rgb"), "--depth-dir", str(root / "depth")], \
        f"{n} rendered 640x480 frames (rgbd_repair.data.synthetic; {data} has no {source})"


def _table() -> dict[int, tuple[int, str]]:
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            out[int(d.name)] = (ppid, cmd)
    return out


def _descendants(root: int, table: dict) -> list[int]:
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        kids.setdefault(ppid, []).append(pid)
    out, stack = [], [root]
    while stack:
        p = stack.pop()
        for k in kids.get(p, []):
            out.append(k)
            stack.append(k)
    return out


class MemorySampler(threading.Thread):
    """Peak RSS (MB) of each worker process of a command, and of the whole process tree, every 0.2 s."""

    def __init__(self, pid: int, ray: bool) -> None:
        super().__init__(daemon=True)
        self.pid, self.ray, self.stop = pid, ray, threading.Event()
        self.workers: dict[int, float] = {}
        self.tree = self.main = 0.0

    def run(self) -> None:
        while not self.stop.is_set():
            table = _table()
            pids = _descendants(self.pid, table)
            total = rss_mb(self.pid)
            for p in pids:
                mb = rss_mb(p)
                if mb != mb:
                    continue
                total += mb
                cmd = table[p][1]
                if ("FrameRepairer" in cmd) if self.ray else ("spawn_main" in cmd):
                    self.workers[p] = max(self.workers.get(p, 0.0), mb)
            self.main = max(self.main, rss_mb(self.pid) if total == total else 0.0)
            if total == total:
                self.tree = max(self.tree, total)
            self.stop.wait(0.2)


def run_config(name: str, extra: list[str], inputs: list[str], root: Path, weights: str, n: int) -> dict:
    out = root / f"out_{name.replace(' ', '_').replace('-', '')}"
    cmd = [sys.executable, "-m", "rgbd_repair.cli", "repair", *inputs, "--out-dir", str(out), "--weights", weights,
           "--quiet", *extra]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mem = MemorySampler(proc.pid, ray="ray" in extra)
    mem.start()
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    mem.stop.set()
    mem.join()
    if proc.returncode != 0:
        raise SystemExit(f"{name}: exit {proc.returncode}\n{stderr}")
    files = [p for p in out.iterdir() if p.suffix in (".png", ".npy")]
    if len(files) != n:
        raise SystemExit(f"{name}: {len(files)} outputs, expected {n}")
    mt = sorted(p.stat().st_mtime for p in files)
    steady = (len(mt) - 1) / max(mt[-1] - mt[0], 1e-9)
    res = {"config": name, "frames": n, "wall_s": wall, "fps_wall": n / wall, "fps_steady": steady,
           "startup_s": wall - n / steady, "worker_rss_mb": sorted(round(v) for v in (mem.workers or {proc.pid: mem.main}).values()),
           "tree_rss_mb": round(mem.tree), "summary": stdout.strip().splitlines()[-1] if stdout.strip() else ""}
    man = out / MANIFEST_NAME
    if man.exists():
        ms = [json.loads(line).get("ms") for line in man.read_text().splitlines() if '"status":"ok"' in line]
        ms = [m for m in ms if m is not None]
        if ms:
            res["actor_ms_median"] = statistics.median(ms)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--source", default="tum_fr1_xyz")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--weights", default="realtime")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    busy = training_running()
    if busy:
        print("warning: a training job runs on this machine; these numbers are not to be published", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="ray_throughput_") as tmp:
        root = Path(tmp)
        inputs, what = make_inputs(root, Path(a.data), a.source, a.frames)
        peak0 = measure_peak_gflops()
        rows = [run_config(name, extra, inputs, root, a.weights, a.frames)
                for name, extra in (("--workers 1", ["--workers", "1"]), ("--workers 2", ["--workers", "2"]),
                                    ("--engine ray", ["--engine", "ray"]))]
        peak1 = measure_peak_gflops()
    base = next(r for r in rows if r["config"] == "--workers 2")
    for r in rows:
        r["overhead_ms_per_frame_vs_workers2"] = 1e3 * (1 / r["fps_steady"] - 1 / base["fps_steady"])
    info = {"frames": what, "weights": a.weights, "cpus": os.cpu_count(), "matmul_gflops_before": round(peak0),
            "matmul_gflops_after": round(peak1), "training_job_running": busy, "date": time.strftime("%Y-%m-%d %H:%M"),
            "results": rows}
    if a.json:
        print(json.dumps(info, indent=1))
        return
    print(f"rgbd-repair repair, {what}, weights {a.weights}, {os.cpu_count()} CPUs, {info['date']}; "
          f"matmul peak before: {peak0:.0f} GFLOP/s{'; A TRAINING JOB RUNS' if busy else ''}\n")
    print("| config | wall s | frames/s (wall) | frames/s (steady) | start-up s | overhead ms/frame vs --workers 2 "
          "| RSS per worker MB | RSS all processes MB | in-actor ms/frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['config']} | {r['wall_s']:.1f} | {r['fps_wall']:.2f} | {r['fps_steady']:.2f} | {r['startup_s']:.1f} "
              f"| {r['overhead_ms_per_frame_vs_workers2']:+.1f} | {', '.join(map(str, r['worker_rss_mb'])) or '-'} "
              f"| {r['tree_rss_mb']} | {r.get('actor_ms_median', float('nan')):.1f} |")
    print(f"\nmatmul peak after: {peak1:.0f} GFLOP/s")


if __name__ == "__main__":
    main()
