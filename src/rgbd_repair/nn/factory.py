"""Networks built by architecture name."""

from __future__ import annotations

from torch import nn

from .completion import CompletionNet, GuidedCompletion, Refiner
from .error_head import ErrorHead
from .mixer import FillMixer
from .super_resolution import FastGuidedSR, GuidedSR, SuperResolutionNet

_ARCHS = {"completion": CompletionNet, "completion_guided": GuidedCompletion, "sr": SuperResolutionNet, "sr_fast": FastGuidedSR, "sr_guided": GuidedSR,
          "refiner": Refiner, "error_head": ErrorHead, "mixer": FillMixer}


def build_model(arch: str, **kwargs) -> nn.Module:
    """Build a model by architecture name (``completion``, ``sr``, ``sr_fast``, ``refiner``) and arguments."""
    if arch not in _ARCHS:
        raise ValueError(f"unknown architecture {arch!r}; one of {sorted(_ARCHS)}")
    return _ARCHS[arch](**kwargs)
