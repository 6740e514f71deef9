"""Per-module latency at several frame sizes against the FLOP floor measured in the same run.

    python benchmarks/bench_modules.py [--weights default] [--sizes 320x240,640x480,1280x960] [--backend torch]

Prints one markdown table per size (see rgbd_repair.evaluation.bench). Do not run it beside a training job.
"""

from __future__ import annotations

import argparse

from rgbd_repair.evaluation.bench import format_table, run_bench


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default="default")
    ap.add_argument("--sizes", default="320x240,640x480,1280x960")
    ap.add_argument("--backend", default="torch")
    ap.add_argument("--runs", type=int, default=10)
    a = ap.parse_args()
    for size in a.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        print(format_table(run_bench(a.weights, (w, h), a.backend, a.runs)))
        print()


if __name__ == "__main__":
    main()
