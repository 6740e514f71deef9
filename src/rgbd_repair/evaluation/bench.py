"""``rgbd-repair bench``: per-module latency against the machine's arithmetic floor.

The floor is measured in the same run: a large float32 matmul gives the machine's achievable
GFLOP/s, and each module's FLOP count (PyTorch's FLOP counter, multiply-add = 2) divided by it
is the time it could not beat. "peak MB" is the resident memory one more call of the module adds,
at its peak, to what the process held before it (sampled every millisecond, after the timed
calls, so that the sampling does not slow them). Never run it beside a training job: they share the cores.
"""

from __future__ import annotations

import resource
import threading
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from ..data.synthetic import demo_frame
from ..io.depth import read_depth
from ..io.images import read_rgb
from ..io.index import read_index
from ..pipeline.repairer import Repairer


def measure_peak_gflops(n: int = 2048, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def count_gflop(call) -> float:
    """GFLOP of the matmuls and convolutions PyTorch runs in ``call()`` (the counter sees those
    only: an element-wise call, the bilateral filter, has no FLOP floor and reports NaN)."""
    with FlopCounterMode(display=False) as fc, torch.inference_mode():
        call()
    total = fc.get_total_flops()
    return total / 1e9 if total > 0 else float("nan")


def time_call(fn, warmup: int = 3, runs: int = 15) -> float:
    """Median wall time in ms after warm-up."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def rss_mb(pid: int | str = "self") -> float:
    """Resident memory of a process in MB, from /proc (NaN where it cannot be read)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


class _PeakRss:
    """Samples this process's resident memory every millisecond while the block runs;
    ``.extra_mb`` is the peak above the level at entry (NaN where /proc is absent)."""

    def __enter__(self) -> "_PeakRss":
        self.start = rss_mb()
        self.peak = self.start
        self._stop = threading.Event()

        def sample() -> None:
            while not self._stop.is_set():
                self.peak = max(self.peak, rss_mb())
                self._stop.wait(0.001)

        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.extra_mb = self.peak - self.start


def test_frames(data: str, per_source: int, sources=None, size: tuple[int, int] = (480, 640),
                skip=("middlebury",)) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Up to ``per_source`` real test frames ``(rgb, depth metres)`` of each source of
    ``index.csv`` under ``data`` (only ``sources`` when given), of ``size`` (h, w), the
    benchmarks' inputs; sources whose name starts with one of ``skip`` are left out."""

    frames: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for f in read_index(data, split="test"):
        if (sources is not None and f.source not in sources) or f.source.startswith(tuple(skip)):
            continue
        lst = frames.setdefault(f.source, [])
        if len(lst) < per_source:
            rgb, depth = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
            if depth.shape == size:
                lst.append((rgb, depth))
    return {k: v for k, v in frames.items() if v}


def worst_case_frames(w: int, h: int, seed: int = 0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Frames that stress content-dependent latency, beside the rendered demo frame: uniform
    noise depth (0.3-8 m) with random colour, the demo frame with 90% of its pixels missing,
    and a frame with a single valid pixel."""

    rng = np.random.default_rng(seed)
    demo = demo_frame(w, h)
    noise = rng.uniform(0.3, 8.0, (h, w)).astype(np.float32)
    noise[rng.random((h, w)) < 0.3] = 0
    colour = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    holes = np.where(rng.random((h, w)) < 0.9, 0, demo.depth_true).astype(np.float32)
    single = np.zeros((h, w), np.float32)
    single[h // 2, w // 2] = 2.0
    return {"typical": (demo.rgb, demo.depth_raw), "noise + random colour": (colour, noise),
            "90% holes": (demo.rgb, holes), "one valid pixel": (demo.rgb, single)}


def run_bench(weights: str = "default", size: tuple[int, int] = (640, 480), backend: str = "torch",
              runs: int = 15, worst_case: bool = False) -> dict:
    w, h = size
    peak = measure_peak_gflops()
    rep = Repairer.from_pretrained(weights, backend=backend)
    frame = demo_frame(w, h)
    rows = []
    # the FLOPs are counted on the same calls through PyTorch (ONNX Runtime's are not visible to the counter)
    counter = rep if backend == "torch" else Repairer.from_pretrained(weights, backend="torch")
    cs = rep.completion_grid((h, w))  # the grid it runs on
    calls = [("complete", lambda r: r.complete(frame.rgb, frame.depth_raw)),
             ("refine", lambda r: r.refine(frame.rgb, frame.depth_raw))]
    for s in rep.scales:
        lr_d = np.ascontiguousarray(frame.depth_true[s // 2 :: s, s // 2 :: s][: h // s, : w // s])
        calls.append((f"upsample x{s}", lambda r, lr_d=lr_d, s=s: r.upsample(frame.rgb, lr_d, s)))
    calls.append(("complete + refine", lambda r: r.repair(frame.rgb, frame.depth_raw)))
    if 4 in rep.scales:  # the largest output a user asks for: 4x the frame, in tiles
        calls.append((f"repair x4 ({w}x{h} -> {4 * w}x{4 * h})", lambda r: r.repair(frame.rgb, frame.depth_raw, scale=4)))
    for name, fn in calls:
        big = name.startswith("repair x4")
        gflop = float("nan") if big else count_gflop(lambda fn=fn: fn(counter))
        call = (lambda fn=fn: fn(rep))
        ms = time_call(call, warmup=1 if name.startswith("repair x4") else 3,
                       runs=max(3, runs // 5) if name.startswith("repair x4") else runs)
        with _PeakRss() as mem:  # apart from the timed calls: the sampling thread takes the GIL
            call()
        floor_ms = 1e3 * gflop / peak if np.isfinite(gflop) else float("nan")
        rows.append({"module": name, "median_ms": ms, "fps": 1e3 / ms, "gflop": gflop,
                     "gflop_per_s": gflop / (ms / 1e3) if np.isfinite(gflop) else float("nan"),
                     "floor_ms": floor_ms, "ratio_to_floor": ms / floor_ms if np.isfinite(floor_ms) else float("nan"),
                     "peak_extra_mb": mem.extra_mb})
    worst = []
    if worst_case:
        frames = worst_case_frames(w, h)
        calls = {"complete": lambda c, dd: rep.complete(c, dd), "refine": lambda c, dd: rep.refine(c, dd),
                 "complete + refine": lambda c, dd: rep.repair(c, dd)}
        def low_res(dd: np.ndarray, s: int) -> np.ndarray:  # the frame's every s-th pixel, at least one valid
            lr = np.ascontiguousarray(dd[s // 2 :: s, s // 2 :: s][: h // s, : w // s])
            if not (lr > 0).any():
                lr[lr.shape[0] // 2, lr.shape[1] // 2] = 2.0
            return lr

        for s in rep.scales:
            calls[f"upsample x{s}"] = lambda c, dd, s=s: rep.upsample(c, low_res(dd, s), s)
        for name, fn in calls.items():
            times = {}
            for kind, (c, dd) in frames.items():
                times[kind] = time_call(lambda c=c, dd=dd: fn(c, dd), warmup=2, runs=max(3, runs // 3))
            worst.append({"module": name, **times, "worst_over_typical": max(times.values()) / times["typical"]})
    return {"size": f"{w}x{h}", "backend": backend, "weights": rep.name, "threads": torch.get_num_threads(),
            "completion_scale": cs, "refiner_window": rep.modules["refiner"].config["window"],
            "peak_gflop_per_s": peak, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rows": rows, "worst_case": worst}


def format_table(res: dict) -> str:
    lines = [f"rgbd-repair bench: {res['size']}, backend {res['backend']}, weights {res['weights']} "
             f"(completion on 1/{res['completion_scale']} grid, refiner window {res['refiner_window']}), "
             f"{res['threads']} threads, matmul peak {res['peak_gflop_per_s']:.1f} GFLOP/s, peak RSS {res['peak_rss_mb']:.0f} MB",
             "", "| module | median ms | fps | GFLOP | GFLOP/s | floor ms | x floor | peak MB |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        f = lambda v, p=1: "-" if not np.isfinite(v) else f"{v:.{p}f}"  # noqa: E731
        lines.append(f"| {r['module']} | {f(r['median_ms'])} | {f(r['fps'])} | {f(r['gflop'], 2)} | "
                     f"{f(r['gflop_per_s'])} | {f(r['floor_ms'])} | {f(r['ratio_to_floor'], 2)} | {f(r['peak_extra_mb'], 0)} |")
    if res.get("worst_case"):
        kinds = [k for k in res["worst_case"][0] if k not in ("module", "worst_over_typical")]
        lines += ["", "worst-case inputs (median ms):", "",
                  "| module | " + " | ".join(kinds) + " | worst / typical |", "|---|" + "---|" * (len(kinds) + 1)]
        for r in res["worst_case"]:
            lines.append(f"| {r['module']} | " + " | ".join(f"{r[k]:.1f}" for k in kinds)
                         + f" | {r['worst_over_typical']:.2f} |")
    return "\n".join(lines)
