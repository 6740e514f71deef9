"""Validation on held-out frames, one validator a task."""

from __future__ import annotations

import copy

import numpy as np
import torch

from ..classical.fills import initial_fill
from ..classical.upsampling import sr_base
from ..core.sampling import downsample, upsample
from ..data.augment import completion_holes, zoom_frame
from ..data.holes import HoleGenerator, fit_mask, variant_holes
from ..data.pairs import guided_sr_example
from ..data.sources import OWN_HOLES_MIN, SR_GRID_PROTOCOL
from ..evaluation.metrics import border_band, depth_errors, error_calibration, rmse_cm_cropped
from ..io.depth import read_depth
from ..io.images import read_rgb
from ..nn.common import from_rgbd, to_rgbd
from ..pipeline.repairer import Repairer
from .config import TrainConfig
from .losses import error_head_inputs


def _ratio_table(per: dict[str, list[tuple[float, float]]], unit: str, ref: str) -> dict[str, float]:
    """Per source the mean of ours and of the reference method (``(ours, ref)`` pairs per frame),
    and ``ratio_to_<ref>``: the mean over sources of their ratio, the selection key."""
    res = {}
    for source, v in per.items():
        res[f"{source}_rmse_{unit}"] = float(np.mean([a for a, _ in v]))
        res[f"{source}_{ref}_{unit}"] = float(np.mean([b for _, b in v]))
    res[f"ratio_to_{ref}"] = float(np.mean([res[f"{s}_rmse_{unit}"] / res[f"{s}_{ref}_{unit}"] for s in per]))
    return res


class _GuidedValidator:
    """Validation of :class:`rgbd_repair.nn.super_resolution.GuidedSR` on the held-out frames of
    :func:`rgbd_repair.data.guided_sr_frames` (NYU-v2, RGB-D-D, 7-Scenes): x4, even frames on the
    center grid with bicubic down-sampling (the literature's protocol), odd frames on the corner
    grid with every 4th pixel (ours); with ``grid`` ``center`` or ``corner``, every frame on that
    grid (a network for one grid). RMSE in cm over valid pixels after a 6-pixel crop; the
    selection key is the mean over sources of our RMSE divided by bicubic up-sampling's."""

    key = "ratio_to_bicubic"

    def __init__(self, frames, scale: int = 4, grid: str = "both", base: str = "bicubic") -> None:
        self.items, self.scale = [], scale
        for i, f in enumerate(frames):
            rgb, ref = f.load()
            h, w = min(rgb.shape[0], ref.shape[0]), min(rgb.shape[1], ref.shape[1])
            g = grid if grid != "both" else ("center" if i % 2 == 0 else "corner")
            method = SR_GRID_PROTOCOL[g]
            H, W = (h // scale) * scale, (w // scale) * scale
            rgb, ref = rgb[:H, :W], ref[:H, :W]
            x, mu, lr = guided_sr_example(rgb, ref, scale, method, g, base)
            bic = upsample(lr, scale, "bicubic", g)
            self.items.append((f.source, x[None], mu[None], ref, rmse_cm_cropped(bic, ref)))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        per: dict[str, list[tuple[float, float]]] = {}
        for source, x, mu, ref, bic in self.items:
            pred = model(x.to(device), mu.to(device))[0, 0].clamp_min(0).cpu().numpy()
            per.setdefault(source, []).append((rmse_cm_cropped(pred, ref), bic))
        model.train()
        return _ratio_table(per, "cm", "bicubic")


class CompletionValidator:
    """Validation of :class:`rgbd_repair.nn.completion.GuidedCompletion` on the held-out frames of
    :func:`rgbd_repair.data.completion_frames` (121 frames, 4 sources), whole frames, with
    fixed holes (seed 1) by the evaluation protocol (:func:`rgbd_repair.data.completion_holes`;
    frames without holes borrow a training sensor frame's hole map). Per source the mean
    per-frame RMSE on the hidden pixels, and OpenCV Telea's (the best fast classical fill); the
    selection key is the mean over sources of our RMSE divided by Telea's. ``completion_scale``
    > 1 scores the network as the Repairer runs it on every n-th pixel (``Repairer.complete``:
    the grid, its bilinear interpolation back, the depth floor), where a network meant for that
    grid is chosen. ``upside_down``: the same frames and holes turned upside down as well,
    reported beside the key (``upside_down_ratio_to_telea``), never in it; ``zoom`` > 0 likewise
    each frame's centre magnified that much (:func:`rgbd_repair.data.zoom_frame`: a narrow-field
    camera), its holes drawn on the magnified frame (``zoom_ratio_to_telea``)."""

    key = "ratio_to_telea"

    def __init__(self, frames, donors, seed: int = 1, completion_scale: int = 1, variants=(),
                 upside_down: bool = False, zoom: float = 0.0) -> None:
        self.completion_scale = completion_scale
        self.items = []
        for i, f in enumerate(frames):
            rgb, ref = f.load()
            cases = [(f.source, completion_holes(ref, np.random.default_rng([seed, i]), donors))]
            if upside_down:  # the same frame and holes turned upside down: reported apart, not in the key
                turned = (rgb[::-1], ref[::-1], cases[0][1][::-1])
                self._add(f"{f.source}{TURNED}", *turned)
            if zoom:  # the frame's centre magnified, its holes drawn there: reported apart, not in the key
                zrgb, zref = zoom_frame(rgb, ref, zoom)
                self._add(f"{f.source}{ZOOMED}", zrgb, zref,
                          completion_holes(zref, np.random.default_rng([seed, i, 9]), donors))
            if variants:  # the yardstick's hole geometries, each scored as a source of its own
                own = ref <= 0
                if own.mean() < OWN_HOLES_MIN:
                    own = fit_mask(donors[int(np.random.default_rng([seed, i, 99]).integers(len(donors)))], ref.shape)
                cases += [(f"{f.source}@{v}", variant_holes(v, own, np.random.default_rng([seed, i, 100 + k])) & (ref > 0))
                          for k, v in enumerate(variants)]
            for key, hidden in cases:
                self._add(key, rgb, ref, hidden)

    def _add(self, key, rgb, ref, hidden) -> None:
        """One validation case: the frame with ``hidden`` removed, its fills' inputs and Telea's scores."""
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        band = border_band(ref.shape)
        rgb, ref, hidden = (np.ascontiguousarray(a) for a in (rgb, ref, hidden))
        raw = np.where(hidden, 0, ref).astype(np.float32)
        if not hidden.any() or not (raw > 0).any():  # nothing hidden to score, or nothing left to fill from
            return
        telea = initial_fill(raw)
        self.items.append((key, t(raw)[None, None], t(raw > 0)[None, None], t(rgb).permute(2, 0, 1)[None],
                           t(initial_fill(raw, "nearest"))[None, None], ref, hidden,
                           _rmse(telea, ref, hidden), hidden & band, _rmse(telea, ref, hidden & band)))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        # a step net reads its grid's fill, a propagation net its own fill: the Repairer makes both
        if self.completion_scale > 1 or getattr(model, "step", 1) > 1 or getattr(model, "fill", "nearest") != "nearest":
            # a copy: the Repairer's runner re-lays the weights out in place for inference
            rep = Repairer(copy.deepcopy(model), device=str(device), completion_scale=self.completion_scale,
                           completion_reference=None)  # that grid whatever the frame's size
            res = self.score(lambda d, m, rgb, b: rep.complete(
                rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8), d[0, 0].numpy()).depth)
        else:
            res = self.score(lambda d, m, rgb, b: model(d.to(device), m.to(device), rgb.to(device), b.to(device))[0, 0]
                             .cpu().numpy())
        model.train()
        return res

    def score(self, fn) -> dict[str, float]:
        """The table for any completion ``fn(depth, mask, rgb, base) -> depth`` ((1,C,H,W) tensors
        in, ``base`` the nearest fill; an (H, W) array out), e.g. a :class:`rgbd_repair.Repairer`
        at another completion scale."""
        per: dict[str, list[tuple[float, float]]] = {}
        apart: dict[str, dict[str, list[tuple[float, float]]]] = {}  # suffix -> source -> scores
        border = []
        for source, d, m, rgb, base, ref, hidden, telea, edge, telea_edge in self.items:
            pred = fn(d, m, rgb, base)
            suffix = next((a for a in APART if source.endswith(a)), None)
            (apart.setdefault(suffix, {}) if suffix else per).setdefault(source, []).append(
                (_rmse(pred, ref, hidden), telea))
            if edge.sum() >= BORDER_MIN_PIXELS and not suffix:
                border.append((_rmse(pred, ref, edge), telea_edge))
        res = _ratio_table(per, "m", "telea")
        if border:  # hidden pixels near the image edge, over every frame and hole geometry
            res["border_ratio_to_telea"] = float(np.mean([a for a, _ in border]) / np.mean([b for _, b in border]))
        for suffix, scores in apart.items():  # the frames turned or magnified: beside the key, never in it
            up = _ratio_table(scores, "m", "telea")
            res.update({k: v for k, v in up.items() if k != "ratio_to_telea"})
            res[f"{suffix[1:]}_ratio_to_telea"] = up["ratio_to_telea"]
        return res


BORDER_MIN_PIXELS = 50  # a validation case enters the border score with at least this many hidden pixels there


TURNED = "@upside_down"  # the key suffix of CompletionValidator's frames turned upside down


ZOOMED = "@zoom"  # and of its frames magnified (data.zoom_frame)


APART = (TURNED, ZOOMED)  # the cases scored beside the key, never in it






class ErrorValidator:
    """Validation of an :class:`rgbd_repair.nn.error_head.ErrorHead` on guided completion's validation
    frames (the holes of :class:`CompletionValidator`, and ``variants``), the frozen network's
    fill computed once: ``error_rel_mae`` (the key) the mean over cases of the mean absolute
    difference between predicted and true error over the mean true error, on the hidden pixels;
    the calibration (:func:`error_calibration`) of the 90 % bound over every hidden pixel; and ``fallback_ratio``,
    the mean over cases of the hidden-pixel RMSE when each pixel takes the fill (network's or
    nearest) of lower predicted error, over the network's."""

    key = "error_rel_mae"

    def __init__(self, frames, donors, frozen, seed: int = 1, variants=()) -> None:
        base = CompletionValidator(frames, donors, seed=seed, variants=variants)
        rep = Repairer(copy.deepcopy(frozen), completion_reference=None)  # the fill as the Repairer makes it
        self.items = []
        for key, d, m, rgb, _, ref, hidden, *_ in base.items:
            img = rgb[0].permute(1, 2, 0).numpy().round().astype(np.uint8)
            fill = torch.from_numpy(rep.complete(img, d[0, 0].numpy()).depth)[None, None]
            near, dist = error_head_inputs(d)
            self.items.append((key, rgb, m, fill, near, dist, ref, hidden))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        rel, ratio, preds, errs = [], [], [], []
        for key, rgb, m, fill, near, dist, ref, hidden in self.items:
            p = model(rgb.to(device), m.to(device), fill.to(device), near.to(device), dist.to(device))[0].cpu().numpy()
            f, n = fill[0, 0].numpy(), near[0, 0].numpy()
            e = np.abs(f - ref)[hidden]
            if not e.size:
                continue
            rel.append(float(np.mean(np.abs(p[0][hidden] - e)) / max(np.mean(e), 1e-6)))
            chosen = np.where(p[1] < p[0], n, f)
            ratio.append(_rmse(chosen, ref, hidden) / max(_rmse(f, ref, hidden), 1e-9))
            preds.append(p[2][hidden])
            errs.append(e)
        model.train()
        res = {"error_rel_mae": float(np.mean(rel)), "fallback_ratio": float(np.mean(ratio))}
        res.update(error_calibration(np.concatenate(preds), np.concatenate(errs)))  # of the 90 % bound
        return res


def _rmse(pred: np.ndarray, ref: np.ndarray, region: np.ndarray) -> float:
    return float(np.sqrt(np.mean((pred[region] - ref[region]) ** 2))) if region.any() else float("nan")


class _Validator:
    """Fixed validation frames (held out from training) with fixed holes / down-sampling."""

    def __init__(self, cfg: TrainConfig, frames, bank) -> None:
        self.cfg = cfg
        self.items = []
        gen = HoleGenerator(bank)
        for i, f in enumerate(frames[: cfg.val_frames]):
            rgb, ref = read_rgb(f.rgb_path), read_depth(f.depth_path, f.depth_format)
            if cfg.task == "completion":
                hidden = gen(ref, rgb, np.random.default_rng([cfg.seed + 1, i]))
                self.items.append((rgb, ref, hidden))
            else:
                s = cfg.scale
                h, w = (ref.shape[0] // s) * s, (ref.shape[1] // s) * s
                self.items.append((rgb[:h, :w], ref[:h, :w], None))
        self.baseline = self._bilinear() if cfg.task == "sr" else None

    def _bilinear(self) -> float:
        s = self.cfg.scale
        return float(np.mean([rmse_cm_cropped(upsample(ref[::s, ::s], s, "bilinear"), ref) for _, ref, _ in self.items]))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        out: dict[str, list[float]] = {}
        for rgb, ref, hidden in self.items:
            if self.cfg.task == "completion":
                d_np = np.where(hidden, 0, ref).astype(np.float32)
                mask = torch.from_numpy((~hidden).astype(np.float32))[None, None].to(device)
                base = torch.from_numpy(initial_fill(d_np))[None, None].to(device)
                pred = model(torch.from_numpy(d_np)[None, None].to(device), mask, base)[0, 0].cpu().numpy()
                e = depth_errors(pred, ref, hidden)
                for k in ("rmse", "mae", "rel", "delta1"):
                    out.setdefault(f"hidden_{k}", []).append(e[k])
            else:
                s = self.cfg.scale
                rgb_lr, ref_lr = downsample(rgb, s), downsample(ref, s)
                lr = np.concatenate([rgb_lr.astype(np.float32), ref_lr[:, :, None]], 2)
                x = torch.from_numpy(lr).permute(2, 0, 1)[None].to(device)
                base = torch.from_numpy(sr_base(rgb_lr, ref_lr, s, rgb)).permute(2, 0, 1)[None].to(device)
                y = model(to_rgbd(x[:, :3], x[:, 3:]), to_rgbd(base[:, :3], base[:, 3:]))
                pred = from_rgbd(y)[1][0, 0].cpu().numpy()
                out.setdefault("rmse_cm", []).append(rmse_cm_cropped(pred, ref))
        model.train()
        res = {k: float(np.mean(v)) for k, v in out.items()}
        if self.baseline is not None:
            res["bilinear_rmse_cm"] = self.baseline
        return res

    @property
    def key(self) -> str:
        return "hidden_rmse" if self.cfg.task == "completion" else "rmse_cm"
