"""The paper-size networks alone (no Telea or joint bilateral start), at every scale, torch and onnxruntime.

    python benchmarks/bench_paper_networks.py [--size 640x480] [--runs 10] [--quoted 80]

Times ``CompletionNet`` at the output size and ``SuperResolutionNet`` x2 / x4 / x8 from a 1/s
input to it, untrained (the arithmetic does not depend on the weights), batch 1, median after
warm-up, against two floors: the large-matmul rate measured in the same run and a quoted rate
(``--quoted``, GFLOP/s). ``rgbd-repair bench`` times the shipped modules with their starts; this
script isolates the networks, including scales no weight set ships. Do not run it beside a
training job.
"""

from __future__ import annotations

import argparse

import torch

from rgbd_repair.evaluation.bench import count_gflop, measure_peak_gflops, time_call
from rgbd_repair.nn.export import ort_session
from rgbd_repair.nn.completion import CompletionNet
from rgbd_repair.nn.super_resolution import SuperResolutionNet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--quoted", type=float, default=80.0, help="a quoted peak rate to compare with (GFLOP/s)")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    peak = measure_peak_gflops()
    torch.manual_seed(0)
    d = torch.rand(1, 1, h, w) * 4 + 0.5
    m = (torch.rand(1, 1, h, w) > 0.2).float()
    nets = [("completion", "completion", CompletionNet().eval(), (d * m, m, d))]
    for s in (2, 4, 8):
        nets.append((f"super-resolution x{s}", "sr", SuperResolutionNet(s).eval(),
                     (torch.rand(1, 4, h // s, w // s), torch.rand(1, 4, (h // s) * s, (w // s) * s))))
    print(f"paper-size networks, output {w}x{h}, {torch.get_num_threads()} threads, matmul peak {peak:.1f} GFLOP/s "
          f"(quoted: {a.quoted:.0f})\n")
    print("| network | GFLOP | torch ms | onnxruntime ms | floor ms (measured) | floor ms (quoted) | best x floor (measured) | best x floor (quoted) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, kind, net, inputs in nets:
        gflop = count_gflop(net, *inputs)
        with torch.inference_mode():
            t_torch = time_call(lambda: net(*inputs), warmup=2, runs=a.runs)
        sess = ort_session(kind, net)
        names = [i.name for i in sess.get_inputs()]
        feeds = {n: x.numpy() for n, x in zip(names, inputs)}
        t_ort = time_call(lambda: sess.run(None, feeds), warmup=2, runs=a.runs)
        fm, fq = 1e3 * gflop / peak, 1e3 * gflop / a.quoted
        best = min(t_torch, t_ort)
        print(f"| {name} | {gflop:.2f} | {t_torch:.1f} | {t_ort:.1f} | {fm:.1f} | {fq:.1f} | {best / fm:.2f} | {best / fq:.2f} |")


if __name__ == "__main__":
    main()
