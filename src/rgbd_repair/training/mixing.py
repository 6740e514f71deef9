"""Training the fill mixer (:class:`rgbd_repair.nn.mixer.FillMixer`): its pairs, loss and validator.

A mixer learns where each candidate fill goes wrong, so its pairs come from several completion
networks (``TrainConfig.networks``): the shipped ones on every train source, and the fold
networks of the unseen-frame yardstick on the sources of the camera kind they never saw, so that
it sees a network fail as it fails on a camera outside its training (docs/METHOD.md, departure
31). Each network's fill is made as the Repairer makes it, on a crop of a
:class:`rgbd_repair.data.pairs.GuidedCompletionPairs` sample; the candidates are those the
Repairer gives the mixer (:func:`rgbd_repair.pipeline.stages.mixer_inputs`).
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F

from ..core.errors import RgbdError
from ..data.pairs import GuidedCompletionPairs
from ..data.sources import COMPLETION_FOLDS, COMPLETION_TRAIN, draw_frame
from ..evaluation.metrics import error_calibration
from ..nn.error_head import ERROR_QUANTILE
from ..nn.mixer import grid_upsample_torch
from ..nn.weights import load_module
from ..pipeline.repairer import Repairer
from ..pipeline.stages import mixer_inputs
from .losses import masked_loss
from .validators import CompletionValidator, _rmse


class MixNetwork:
    """One completion network of a mixer's training (an entry of ``TrainConfig.networks``:
    ``{"weights": FILE, "share": p, "holdout": FOLD, "name": label}``): its Repairer (no mixer,
    no error head: the network's own fill) and the sources it serves, those of ``holdout``'s
    fold only (the fold network never saw them) or every source."""

    def __init__(self, entry: dict, device: str = "cpu") -> None:
        unknown = set(entry) - {"weights", "share", "holdout", "name"}
        if "weights" not in entry or unknown:
            raise RgbdError("a mixer network entry is {'weights': FILE, 'share': p, 'holdout': FOLD, 'name': label}, "
                            f"got {entry}")
        self.weights, self.share = str(entry["weights"]), float(entry.get("share", 1.0))
        self.holdout = entry.get("holdout", "")
        if self.holdout and self.holdout not in COMPLETION_FOLDS:
            raise RgbdError(f"unknown holdout fold {self.holdout!r}; one of {', '.join(COMPLETION_FOLDS)}")
        self.name = entry.get("name") or (f"fold_{self.holdout}" if self.holdout else self.weights)
        self.sources = COMPLETION_FOLDS[self.holdout] if self.holdout else None
        self.repairer = Repairer(load_module(self.weights, device=device), device=device, completion_reference=None)

    def serves(self, source: str) -> bool:
        return self.sources is None or source in self.sources

    def fill(self, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """The network's fill of ``depth`` (measured pixels kept), as the Repairer makes it."""
        return self.repairer.complete(rgb, depth).depth


def _uint8(rgb) -> np.ndarray:
    a = rgb.permute(1, 2, 0).numpy() if isinstance(rgb, torch.Tensor) else rgb
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)


class MixPairs:
    """Mixer training pairs: sample ``n`` is ``pairs``' sample ``n`` (full resolution), filled by
    one of ``networks`` drawn from its own stream with their ``share`` among those that serve the
    sample's source, on the mixer's grid ``step``. ``sample(n)``: the mixer's inputs
    (:func:`rgbd_repair.pipeline.stages.mixer_inputs`: ``fill`` (1,c,c) metres, ``rgb``, ``mask``,
    ``classical`` and ``dist`` on the grid), ``target`` and ``scored`` (1,c,c)."""

    MAX_BATCH_FACTOR = GuidedCompletionPairs.MAX_BATCH_FACTOR

    def __init__(self, pairs: GuidedCompletionPairs, networks: list[MixNetwork], step: int, seed: int = 0) -> None:
        self.pairs, self.networks, self.step, self.seed = pairs, networks, step, seed

    def grid(self, step: int) -> int:
        return 1

    def batch_at(self, s: int, batch: int) -> int:
        return batch

    def source_of(self, n: int) -> str:
        """The source of ``pairs``' sample ``n`` (its first draw, repeated)."""
        store, _ = draw_frame(np.random.default_rng([self.pairs.seed, n, 1]), self.pairs.stores, COMPLETION_TRAIN)
        return next(s for s, st in self.pairs.stores.items() if st is store)

    def network_of(self, n: int) -> MixNetwork:
        source = self.source_of(n)
        nets = [m for m in self.networks if m.serves(source)]
        if not nets:
            raise RgbdError(f"no mixer network serves source {source}; give one without a holdout")
        p = np.array([m.share for m in nets], np.float64)
        return nets[int(np.random.default_rng([self.seed, n, 12]).choice(len(nets), p=p / p.sum()))]

    def sample(self, n: int, s: int = 1) -> dict[str, torch.Tensor]:
        b = self.pairs.sample(n, 1)
        rgb, depth = _uint8(b["rgb"]), b["depth"][0].numpy()
        fill = self.network_of(n).fill(rgb, depth)
        keys = ("rgb", "mask", "fill", "classical", "dist")
        x = {k: torch.from_numpy(a[0]) for k, a in zip(keys, mixer_inputs(depth, rgb, fill, self.step))}
        return {**x, "target": b["target"], "scored": b["scored"]}


ERROR_WEIGHT = 0.05  # the error outputs' share of the mixer's loss

CHOICE_TAU = 0.5  # the choice loss's temperature, in relative units (0.05 mu)


def mixer_loss(mixer, b: dict[str, torch.Tensor], choice_weight: float = 0.0) -> torch.Tensor:
    """The mixer's loss on a batch, on the hidden measured pixels: each sample's RMSE of the mix in
    metres (the evaluation's measure, as the completion networks train on it), plus
    :data:`ERROR_WEIGHT` times the error outputs' losses in its relative units
    (:meth:`rgbd_repair.nn.mixer.FillMixer.unit`): the Huber loss (1 unit) between the predicted
    and the mix's absolute error, and the pinball loss of the bound at ``ERROR_QUANTILE``. Robust
    losses there: a crop of near measurements over a far hole makes errors of a hundred units,
    whose squares swamped the batch (seen: batch losses of 500-1,500 against about 1).

    Plus ``choice_weight`` times the choice loss: at each hidden grid pixel, the cross-entropy of
    the softmax weights against a soft choice of the candidates by their own errors there,
    ``softmax(-|c_k - target| / (CHOICE_TAU unit))``. The mix's RMSE alone tells a pixel only how
    far the mix is off, in a batch where one network's fill is right and another's wrong on
    similar inputs; the choice tells it which candidate was right, densely (docs/METHOD.md,
    departure 31)."""
    m = getattr(mixer, "module", mixer)  # DistributedDataParallel or not
    weights, errors, unit = mixer(b["rgb"], b["mask"], b["fill"], b["classical"], b["dist"], grid=True)
    out = m.compose(weights, errors, b["fill"], b["classical"])
    w = b["scored"]
    mix = masked_loss(out[:, :1] - b["target"], w, "rmse")
    err = (out[:, :1].detach() - b["target"]).abs()
    n = w.sum().clamp_min(1.0)
    mean = (F.smooth_l1_loss(out[:, 1:2] / unit, err / unit, reduction="none", beta=1.0) * w).sum() / n
    q = (err - out[:, 2:3]) / unit  # > 0: the bound was too low
    pinball = (torch.maximum(ERROR_QUANTILE * q, (ERROR_QUANTILE - 1.0) * q) * w).sum() / n
    loss = mix + ERROR_WEIGHT * (mean + pinball)
    if choice_weight > 0:
        s = m.step  # every s-th pixel: the grid the weights are on
        wg = w[:, :, ::s, ::s]
        cands = torch.cat([b["fill"][:, :, ::s, ::s], b["classical"]], 1)
        cost = (cands - b["target"][:, :, ::s, ::s]).abs() / (CHOICE_TAU * unit)
        ce = -(torch.softmax(-cost, 1) * torch.log(weights.clamp_min(1e-8))).sum(1, keepdim=True)
        loss = loss + choice_weight * (ce * wg).sum() / wg.sum().clamp_min(1.0)
    return loss


class MixValidator:
    """Validation of a mixer on guided completion's validation frames (every ``every``-th; the
    holes of :class:`CompletionValidator` and ``variants``), each network's fill and the
    candidates computed once, each network on the sources it serves. Per network: the mean over
    sources of the mixed fill's hidden RMSE over Telea's (``<name>_ratio_to_telea``), the
    network's own (``<name>_network_ratio``) and the per-pixel best candidate's
    (``<name>_oracle_ratio``, a bound no mix passes); the key, ``ratio_to_telea``, is the mean
    over networks; and the calibration of the mix's 90 % bound over every hidden pixel."""

    key = "ratio_to_telea"

    def __init__(self, frames, donors, networks: list[MixNetwork], step: int, variants=(), every: int = 4,
                 seed: int = 1) -> None:
        base = CompletionValidator(frames[::every], donors, seed=seed, variants=variants)
        self.items = []
        for net in networks:
            for key, d, m, rgb, _, ref, hidden, telea, *_ in base.items:
                if not net.serves(key.split("@")[0]):
                    continue
                img, depth = _uint8(rgb[0]), d[0, 0].numpy()
                inputs = tuple(torch.from_numpy(a) for a in mixer_inputs(depth, img, net.fill(img, depth), step))
                self.items.append((net.name, key, inputs, ref, hidden, telea))

    @torch.no_grad()
    def __call__(self, model, device) -> dict[str, float]:
        model.eval()
        per: dict[str, dict[str, list[tuple[float, float, float, float]]]] = {}
        preds, errs = [], []
        for name, key, inputs, ref, hidden, telea in self.items:
            out = model(*(a.to(device) for a in inputs))[0].cpu().numpy()
            up = grid_upsample_torch(inputs[3], model.step, ref.shape)[0].numpy()
            cands = np.concatenate([inputs[2][0].numpy(), up])
            best = cands[np.abs(cands - ref[None]).argmin(0)[None], *np.indices(ref.shape)][0]
            per.setdefault(name, {}).setdefault(key.split("@")[0], []).append(
                (_rmse(out[0], ref, hidden), _rmse(cands[0], ref, hidden), _rmse(best, ref, hidden), telea))
            preds.append(out[2][hidden])
            errs.append(np.abs(out[0] - ref)[hidden])
        model.train()
        res = {}
        for name, sources in per.items():
            for i, what in enumerate(("ratio_to_telea", "network_ratio", "oracle_ratio")):
                res[f"{name}_{what}"] = float(np.mean([np.mean([v[i] for v in vs]) / np.mean([v[3] for v in vs])
                                                       for vs in sources.values()]))
            for source, vs in sources.items():
                ours, telea = np.mean([v[0] for v in vs]), np.mean([v[3] for v in vs])
                res[f"{name}_{source}_ratio_to_telea"] = float(ours / telea)
        res["ratio_to_telea"] = float(np.mean([res[f"{n}_ratio_to_telea"] for n in per]))
        res.update(error_calibration(np.concatenate(preds), np.concatenate(errs)))
        return res


def mix_networks(entries: list[dict], device: str = "cpu") -> list[MixNetwork]:
    """The :class:`MixNetwork` s of a config's ``networks`` (each network loaded once)."""
    if not entries:
        raise RgbdError("task mix needs the completion networks whose fills it mixes: set networks to a list of "
                        "{'weights': FILE, 'share': p, 'holdout': FOLD}")
    return [MixNetwork(copy.deepcopy(e), device) for e in entries]
