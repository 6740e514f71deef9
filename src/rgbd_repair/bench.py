"""``rgbd-repair bench``: per-module latency against the machine's arithmetic floor.

The floor is measured in the same run: a large float32 matmul gives the machine's achievable
GFLOP/s, and each module's FLOP count (PyTorch's FLOP counter, multiply-add = 2) divided by it
is the time it could not beat. "peak MB" is the resident memory one more call of the module adds,
at its peak, to what the process held before it (sampled every millisecond, after the timed
calls, so that the sampling does not slow them). Never run it beside a training job: they share the cores.
"""

from __future__ import annotations

import json
import resource
import time

import numpy as np
import torch

__all__ = ["measure_peak_gflops", "count_gflop", "time_call", "rss_mb", "run_bench", "add_bench_parser"]


def measure_peak_gflops(n: int = 2048, repeats: int = 5) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def count_gflop(module: torch.nn.Module, *inputs: torch.Tensor) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc, torch.inference_mode():
        module(*inputs)
    total = fc.get_total_flops()
    # the counter sees matmuls and convolutions only: an element-wise module (the bilateral
    # filter) has no FLOP floor to compare with, and reports NaN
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
        import threading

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


def run_bench(weights: str = "default", size: tuple[int, int] = (640, 480), backend: str = "torch",
              runs: int = 15) -> dict:
    from .models import to_rgbd
    from .repairer import Repairer
    from .synthetic import demo_frame

    w, h = size
    peak = measure_peak_gflops()
    rep = Repairer.from_pretrained(weights, backend=backend)
    frame = demo_frame(w, h)
    rows = []
    d = torch.from_numpy(frame.depth_raw)[None, None]
    rgb = torch.from_numpy(frame.rgb.astype(np.float32)).permute(2, 0, 1)[None]
    cs = rep.completion_scale  # the network's arithmetic is counted on the grid it runs on
    dc = d[..., ::cs, ::cs].contiguous()
    mc = (dc > 0).float()
    mods = [("complete", rep.modules["completion"], (dc, mc, dc), lambda: rep.complete(frame.rgb, frame.depth_raw)),
            ("refine", rep.modules["refiner"], (d, rgb), lambda: rep.refine(frame.rgb, frame.depth_raw))]
    for s in rep.scales:
        lr_rgb, lr_d = frame.rgb[::s, ::s], frame.depth_raw[::s, ::s]
        x = to_rgbd(torch.from_numpy(lr_rgb.astype(np.float32)).permute(2, 0, 1)[None],
                    torch.from_numpy(lr_d)[None, None])
        mods.append((f"upsample x{s}", rep.modules[f"sr_x{s}"], (x,),  # base: bilinear inside
                     lambda lr_d=lr_d, s=s: rep.upsample(frame.rgb, np.where(lr_d > 0, lr_d, 1.0).astype(np.float32), s)))
    mods.append(("complete + refine", None, None, lambda: rep.repair(frame.rgb, frame.depth_raw)))
    for name, module, inputs, call in mods:
        gflop = count_gflop(module, *inputs) if module is not None else float("nan")
        ms = time_call(call, runs=runs)
        with _PeakRss() as mem:  # apart from the timed calls: the sampling thread takes the GIL
            call()
        floor_ms = 1e3 * gflop / peak if np.isfinite(gflop) else float("nan")
        rows.append({"module": name, "median_ms": ms, "fps": 1e3 / ms, "gflop": gflop,
                     "gflop_per_s": gflop / (ms / 1e3) if np.isfinite(gflop) else float("nan"),
                     "floor_ms": floor_ms, "ratio_to_floor": ms / floor_ms if np.isfinite(floor_ms) else float("nan"),
                     "peak_extra_mb": mem.extra_mb})
    return {"size": f"{w}x{h}", "backend": backend, "weights": rep.name, "threads": torch.get_num_threads(),
            "completion_scale": cs, "refiner_window": rep.modules["refiner"].config["window"],
            "peak_gflop_per_s": peak, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rows": rows}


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
    return "\n".join(lines)


def add_bench_parser(add) -> None:
    sp = add("bench", "time each module against the machine's measured arithmetic floor")
    sp.add_argument("--size", default="640x480", help="output frame size WxH (default 640x480)")
    sp.add_argument("--profile", default="default", help="weight set name or path (default: default)")
    sp.add_argument("--backend", default="torch", choices=["torch", "onnxruntime"])
    sp.add_argument("--runs", type=int, default=15)
    sp.add_argument("--json", action="store_true", help="print JSON instead of the table")
    sp.set_defaults(func=_cmd_bench)


def _cmd_bench(args) -> int:
    from .errors import RgbdError

    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise RgbdError(f"--size {args.size!r}: give WxH, e.g. 640x480") from None
    res = run_bench(args.profile, (w, h), args.backend, args.runs)
    if args.json:  # strict JSON: a missing FLOP floor is null, not NaN
        res["rows"] = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                       for r in res["rows"]]
        print(json.dumps(res, indent=1, allow_nan=False))
    else:
        print(format_table(res))
    return 0
