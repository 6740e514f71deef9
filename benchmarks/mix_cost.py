"""What the mixing stage costs: complete + refine with and without the fill mixer, on real frames.

    python benchmarks/mix_cost.py [--data ../shared/data] [--weights default,realtime] [--mixer FILE] [--frames 3] [--runs 10]

For each weight set, ``Repairer.repair`` (complete + refine, 640x480) as it ships, and the same
networks with a :class:`rgbd_repair.nn.FillMixer` after completion: the set's own mixer where it
has one, else ``--mixer`` (a trained file) or an untrained mixer of ``configs/default/mixer.json``'s
size (the cost does not depend on the weights). Also the stage's parts on one frame: the classical
candidates (Telea and propagation on the mixer's grid) and the mixer alone (the one the table timed,
on its own grid step). Real test frames of every source (``--frames`` each), a 300x400 hole cut
into a TUM frame (the candidates' cost grows with the holes) and sensor noise of 1e-39 m (denormal
floats); the median of ``--runs`` calls of each, the two Repairers called in turn, after 3 warm-up
calls; the matmul peak before and after. Do not run it beside a training job.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from rgbd_repair import Repairer
from rgbd_repair.classical.candidates import classical_candidates
from rgbd_repair.evaluation.bench import measure_peak_gflops, test_frames, time_call
from rgbd_repair.nn import FillMixer, load_module
from rgbd_repair.pipeline.stages import mixer_inputs


def _interleaved_ms(fa, fb, runs: int) -> tuple[float, float]:
    """The medians of ``fa`` and ``fb`` timed in turn (the machine's speed moves within minutes)."""
    for _ in range(3):
        fa(), fb()
    ta, tb = [], []
    for _ in range(runs):
        for fn, ts in ((fa, ta), (fb, tb)):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ta)), 1e3 * float(np.median(tb))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--weights", default="default,realtime")
    ap.add_argument("--mixer", default="", help="a trained mixer file for sets without one (default: untrained)")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--runs", type=int, default=10)
    a = ap.parse_args()
    frames = test_frames(a.data, a.frames)
    inputs = [(src, rgb, d) for src, lst in frames.items() for rgb, d in lst]
    tum = next((x for x in inputs if x[0].startswith("tum")), inputs[0])
    cut = tum[2].copy()
    cut[90:390, 120:520] = 0
    noisy = np.where(tum[2] > 0, tum[2] + np.float32(1e-39), 0).astype(np.float32)
    inputs += [("tum + 300x400 hole", tum[1], cut), ("tum + denormal noise", tum[1], noisy)]
    cfg = json.loads((Path(__file__).parent.parent / "configs/default/mixer.json").read_text())
    print(f"complete + refine, Repairer.repair, 640x480, {torch.get_num_threads()} threads, median of {a.runs} runs "
          f"after 3 warm-up calls; matmul peak before: {measure_peak_gflops():.0f} GFLOP/s\n")
    print("| weights | input | holes % | without the mixer ms | with the mixer ms | ratio |")
    print("|---|---|---|---|---|---|")
    for name in a.weights.split(","):
        rep = Repairer.from_pretrained(name)
        mixer = rep.modules.get("mixer")
        if mixer is None:
            mixer = load_module(a.mixer) if a.mixer else FillMixer(**cfg["model"]).eval()
        plain = Repairer.from_pretrained(name, mix=False)
        mixed = Repairer(rep.modules["completion"], refiner=rep.modules["refiner"], name=rep.name, mixer=mixer,
                         completion_scale=rep.completion_scale, flip_average=rep.flip_average)
        for src, rgb, d in inputs:
            t0, t1 = _interleaved_ms(lambda: plain.repair(rgb, d), lambda: mixed.repair(rgb, d), a.runs)
            print(f"| {rep.name} | {src} | {100 * (d == 0).mean():.1f} | {t0:.1f} | {t1:.1f} | {t1 / t0:.2f} |")
    src, rgb, d = tum
    step = mixer.step
    fill = plain.complete(rgb, d).depth
    x = [torch.from_numpy(v) for v in mixer_inputs(d, rgb, fill, step)]
    with torch.inference_mode():  # the mixer the table timed (its own grid step)
        t_net = time_call(lambda: mixer(*x), 3, a.runs)
    t_cand = time_call(lambda: classical_candidates(d, rgb, step), 3, a.runs)
    print(f"\nparts on a {src} frame ({100 * (d == 0).mean():.1f} % holes): classical candidates {t_cand:.1f} ms, "
          f"mixer network {t_net:.1f} ms")
    print(f"matmul peak after: {measure_peak_gflops():.0f} GFLOP/s")


if __name__ == "__main__":
    main()
