"""Score guided super-resolution weights on the held-out validation frames of
``rgbd_repair.data.guided_sr_frames`` (NYU-v2 and RGB-D-D train-split frames held out of
training, 7-Scenes never trained on), every frame on both pixel grids and at each scale: the
center grid with bicubic down-sampling (the literature's protocol) and the corner grid with
every s-th pixel (ours), beside bicubic and joint bilateral up-sampling. RMSE in cm over valid
pixels after a 6-pixel crop, per frame then the mean. This is where super-resolution weights
are chosen; the test splits are only for the final tables.

    python tools/validate_sr.py --weights A.safetensors [B.safetensors ...] [--scale 4 2] [--regrid-corner] [--flip] [--json out.json]

``--regrid-corner`` also scores each network on corner-grid input resampled onto the center grid
first (``rgbd_repair.core.sampling.regrid``) and run as center-grid input (``<weights>@center``): the
"resample at the boundary" alternative to training on the corner grid. ``--flip`` also scores
each network averaged with its run on the mirrored input (``<weights>+flip``): on the center grid
as ``Repairer(sr_flip_average=True)`` runs it; on the corner grid with the mirrored input shifted
by s-1 columns back onto the grid (measured only: the Repairer does not do it).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from rgbd_repair.classical.upsampling import joint_bilateral_upsample
from rgbd_repair.data.sources import SR_GRID_PROTOCOL, guided_sr_frames
from rgbd_repair.data.pairs import guided_sr_example
from rgbd_repair.evaluation.metrics import rmse_cm_cropped
from rgbd_repair.nn.super_resolution import guided_inputs
from rgbd_repair.core.sampling import regrid, upsample
from rgbd_repair.nn.weights import load_module



def _corner_mirror_average(net, rgb: np.ndarray, lr: np.ndarray, s: int, mu, plain: np.ndarray) -> np.ndarray:
    """Corner-grid input mirrored: low-resolution pixel i (at i*s) lands at W-1-i*s, s-1
    columns right of the corner grid, so the mirrored colour is shifted left by s-1 (its last
    s-1 columns repeated); the output's column k is column W-s-k of the frame, and the frame's
    last s-1 columns keep the plain output."""
    W = lr.shape[1] * s
    rgb_m = np.ascontiguousarray(rgb[:, ::-1][:, s - 1 :])
    rgb_m = np.concatenate([rgb_m, np.repeat(rgb_m[:, -1:], s - 1, axis=1)], 1)
    t_rgb = torch.from_numpy(rgb_m.astype(np.float32)).permute(2, 0, 1)[None]
    t_lr = torch.from_numpy(np.ascontiguousarray(lr[:, ::-1], dtype=np.float32))[None, None]
    xm, _ = guided_inputs(t_rgb, t_lr, s, "corner", mu[None], base=net.base)
    out = net(xm, mu[None])[0, 0].clamp_min(0).numpy()
    avg = plain.copy()
    avg[:, : W - s + 1] = 0.5 * (plain[:, : W - s + 1] + out[:, W - s :: -1])
    return avg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", nargs="+", required=True, help=".safetensors files of GuidedSR networks")
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--scale", type=int, nargs="+", default=[4])
    ap.add_argument("--regrid-corner", action="store_true",
                    help="also run corner-grid input resampled onto the center grid")
    ap.add_argument("--flip", action="store_true",
                    help="also score each network averaged with its run on the left-right mirrored input (<weights>+flip)")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    torch.set_num_threads(2)
    torch.set_flush_denormal(True)
    nets = {w: load_module(w).eval() for w in a.weights}
    _, val = guided_sr_frames(a.data)
    scores: dict[tuple, list[float]] = {}  # (scale, grid, source, method) -> per-frame RMSE
    for f in val:
        rgb, ref = f.load()
        for s in a.scale:
            h, w = min(rgb.shape[0], ref.shape[0]) // s * s, min(rgb.shape[1], ref.shape[1]) // s * s
            rgb_c, ref_c = rgb[:h, :w], ref[:h, :w]
            for grid, method in SR_GRID_PROTOCOL.items():  # how each grid's low resolution is made
                x, mu, lr = guided_sr_example(rgb_c, ref_c, s, method, grid)
                t_rgb = torch.from_numpy(rgb_c.astype(np.float32)).permute(2, 0, 1)[None]
                t_lr = torch.from_numpy(lr.astype(np.float32))[None, None]
                xs = {"bicubic": x}  # the input of each base the networks correct, from the same lr
                preds = {"bicubic": upsample(lr, s, "bicubic", grid),
                         "joint_bilateral": joint_bilateral_upsample(rgb_c, lr, s, grid)}
                with torch.no_grad():
                    for name, net in nets.items():
                        if net.base not in xs:
                            xs[net.base] = guided_inputs(t_rgb, t_lr, s, grid, mu[None], base=net.base)[0][0]
                        x = xs[net.base]
                        preds[name] = net(x[None], mu[None])[0, 0].clamp_min(0).numpy()
                        if grid == "center" and a.flip:  # the center grid is symmetric under a mirror
                            mirrored = net(x[None].flip(-1), mu[None])[0, 0].flip(-1).clamp_min(0).numpy()
                            preds[f"{name}+flip"] = 0.5 * (preds[name] + mirrored)
                        elif a.flip:  # corner: mirrored, the low-resolution pixels s-1 columns off
                            preds[f"{name}+flip"] = _corner_mirror_average(net, rgb_c, lr, s, mu, preds[name])
                    if grid == "corner" and a.regrid_corner:
                        t_lr_center = torch.from_numpy(regrid(lr, s, "corner", "center"))[None, None]
                        for name, net in nets.items():
                            xc, muc = guided_inputs(t_rgb, t_lr_center, s, "center", base=net.base)
                            preds[f"{name}@center"] = net(xc, muc)[0, 0].clamp_min(0).numpy()
                for name, p in preds.items():
                    scores.setdefault((s, grid, f.source, name), []).append(rmse_cm_cropped(p, ref_c))
    # the methods scored on each grid, in the order they were first scored
    methods_of = {g: list(dict.fromkeys(k[3] for k in scores if k[1] == g)) for g in SR_GRID_PROTOCOL}
    sources = sorted({k[2] for k in scores})
    results = {}
    print(f"{len(val)} validation frames; RMSE cm, mean over frames; last columns: mean over sources of the ratio\n")
    for s in a.scale:
        for grid, method in SR_GRID_PROTOCOL.items():
            print(f"x{s}, {grid} grid ({method} down-sampling)\n")
            print("| method | " + " | ".join(sources) + " | / bicubic | / best classical |")
            print("|---|" + "---|" * (len(sources) + 2))
            mean = {(m, src): float(np.mean(scores[(s, grid, src, m)])) for m in methods_of[grid] for src in sources}
            for m in methods_of[grid]:
                r_bic = np.mean([mean[(m, src)] / mean[("bicubic", src)] for src in sources])
                r_best = np.mean([mean[(m, src)] / min(mean[("bicubic", src)], mean[("joint_bilateral", src)])
                                  for src in sources])
                print(f"| {m} | " + " | ".join(f"{mean[(m, src)]:.3f}" for src in sources)
                      + f" | {r_bic:.3f} | {r_best:.3f} |")
                results[f"x{s}_{grid}_{m}"] = {**{src: mean[(m, src)] for src in sources},
                                               "ratio_to_bicubic": float(r_bic), "ratio_to_best": float(r_best)}
            print()
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
