"""Shipped weights: a registry of named, versioned sets, each file a safetensors inside the package.

A *weight set* (``"default"``, later ``"realtime"``) names one file per module: ``completion``
and ``sr_x<N>`` for each super-resolution scale (:func:`sr_key`; ``sr_x<N>_corner``, where
given, serves every-N-th-pixel input and ``sr_x<N>`` the center grid, else ``sr_x<N>`` both). Each file's safetensors metadata carries the
architecture and its arguments (config and weights travel together, as in
segmentation_models_pytorch), so a file also loads on its own by path. The registry
(``weights/registry.json``) adds what a user needs to choose: the training data, recipe, steps,
wall time, validation metrics, file sizes and sha256 sums, which :func:`load_module` checks, and
each file's ``source``: the config and step it came from and the chain of runs that retrains it
from scratch (as timm's ``pretrained_cfg`` declares a checkpoint beside the file).

Nothing is downloaded. A name that is not in the registry is an error that lists what is.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file

from ..core.errors import RgbdError
from .factory import build_model

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"  # package data: rgbd_repair/weights


_REGISTRY = WEIGHTS_DIR / "registry.json"


_SR_KEY = re.compile(r"sr_x(\d+)(_corner)?")


def sr_key(scale: int, grid: str = "center") -> str:
    """The module name of the super-resolution network for ``scale`` on pixel grid ``grid``:
    ``sr_x4`` (the center grid, and the corner grid too where a set has no ``sr_x4_corner``)."""
    return f"sr_x{scale}" + ("_corner" if grid == "corner" else "")


def parse_sr_key(key: str) -> tuple[int, str] | None:
    """``(scale, grid)`` of a super-resolution module name (:func:`sr_key`), None for others."""
    m = _SR_KEY.fullmatch(key)
    return (int(m.group(1)), "corner" if m.group(2) else "center") if m else None


@dataclass(frozen=True)
class WeightFile:
    module: str          # "completion", "sr_x4", ...
    filename: str
    arch: str
    arch_args: dict
    sha256: str
    size_bytes: int
    metrics: dict = field(default_factory=dict)
    # where the file came from: the ``config`` and ``step`` of the run that wrote it (``run``, its
    # folder under runs/) and the ``chain`` of runs from scratch (each: config, run, step, init)
    source: dict = field(default_factory=dict)

    @property
    def path(self) -> Path:
        return WEIGHTS_DIR / self.filename


@dataclass(frozen=True)
class WeightSet:
    """One named, versioned set of weights with its model card metadata."""

    name: str
    version: str
    description: str
    files: dict[str, WeightFile]
    refiner: dict = field(default_factory=dict)   # Refiner arguments (it has no weights)
    settings: dict = field(default_factory=dict)  # Repairer arguments (completion_scale)
    training: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)

    @property
    def scales(self) -> list[int]:
        return sorted({p[0] for p in map(parse_sr_key, self.files) if p})


def registry() -> dict[str, WeightSet]:
    """Every shipped weight set by name (empty until trained weights are shipped)."""
    if not _REGISTRY.exists():
        return {}
    raw = json.loads(_REGISTRY.read_text())
    out = {}
    for name, e in raw.items():
        files = {m: WeightFile(module=m, **f) for m, f in e["files"].items()}
        out[name] = WeightSet(name=name, version=e["version"], description=e["description"], files=files,
                              refiner=e.get("refiner", {}), settings=e.get("settings", {}),
                              training=e.get("training", {}), metrics=e.get("metrics", {}))
    return out


def get_weight_set(name: str) -> WeightSet:
    reg = registry()
    if name not in reg:
        have = ", ".join(sorted(reg)) or "none yet"
        raise RgbdError(f"no shipped weights named {name!r} (shipped: {have}); pass a .safetensors path or a folder of them")
    return reg[name]


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_metadata(path: str | Path) -> dict:
    """The architecture (``arch``), its arguments (``arch_args``), validation ``metrics`` and
    training ``config`` stored in a weights file."""
    path = Path(path)
    if not path.is_file():
        raise RgbdError(f"{path}: no such weights file")
    try:
        with safe_open(str(path), "pt") as fh:
            meta = fh.metadata() or {}
    except Exception as e:
        raise RgbdError(f"{path}: not a readable safetensors file ({e})") from None
    if "arch" not in meta:
        raise RgbdError(f"{path}: safetensors file without 'arch' metadata; save it with rgbd-repair's training")
    return {"arch": meta["arch"], "arch_args": json.loads(meta.get("arch_args", "{}")),
            "metrics": json.loads(meta.get("metrics", "{}")), "config": json.loads(meta.get("config", "{}"))}


def folder_modules(path: str | Path) -> tuple[dict[Path, list[str]], dict, dict | None]:
    """A weight folder (or one ``.safetensors`` file): ``(files, settings, refiner)``, each file
    with the module names it serves (``completion``, ``error_head``, ``mixer``, ``sr_x4`` ...; a GuidedSR every
    scale of its grid, ``sr_x4_corner`` where ``sr_grid`` is ``corner`` in its config), the folder's
    ``settings.json`` (Repairer arguments) and its ``"refiner"`` (Refiner arguments; None: none given)."""
    p = Path(path)
    files = sorted(p.glob("*.safetensors")) if p.is_dir() else [p]
    if not files:
        raise RgbdError(f"{p}: no .safetensors files in this folder")
    roles: dict[Path, list[str]] = {}
    for f in files:
        meta = read_metadata(f)
        if meta["arch"] in ("completion", "completion_guided"):
            roles[f] = ["completion"]
        elif meta["arch"] in ("error_head", "mixer"):
            roles[f] = [meta["arch"]]
        elif meta["arch"] == "sr_guided":  # one network for every scale
            grid = "corner" if meta["config"].get("sr_grid") == "corner" else "center"
            roles[f] = [sr_key(s, grid) for s in (2, 4, 8)]
        else:
            roles[f] = [sr_key(meta["arch_args"].get("scale", 4))]
    settings = json.loads((p / "settings.json").read_text()) if p.is_dir() and (p / "settings.json").is_file() else {}
    return roles, settings, settings.pop("refiner", None)


def load_module(path: str | Path, expected_sha256: str | None = None, device: str = "cpu") -> torch.nn.Module:
    """Build the module a weights file describes and load its weights (eval mode)."""
    path = Path(path)
    if expected_sha256 is not None and sha256_of(path) != expected_sha256:
        raise RgbdError(f"{path}: sha256 does not match the registry; the installed file is damaged, reinstall the package")
    meta = read_metadata(path)
    model = build_model(meta["arch"], **meta["arch_args"])
    model.load_state_dict(load_file(str(path), device=device))
    return model.to(device).eval()
