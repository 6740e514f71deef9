"""ONNX export that keeps the masked operators, with dynamic height and width.

Graphs (inputs -> outputs, batch 1 or more, any H and W):

* ``completion``: ``depth`` (B,1,H,W) metres, ``mask`` (B,1,H,W), ``base`` (B,1,H,W) the
  initial fill (``baselines.initial_fill``) -> ``depth``
* ``completion_guided``: ``depth`` (B,1,H,W) metres, ``mask`` (B,1,H,W), ``rgb`` (B,3,H,W)
  0..255, ``base`` (B,1,H,W) the nearest fill (``baselines.initial_fill(d, "nearest")``; for a
  network with ``step`` k > 1 the fill of its grid, ``initial_fill(d[::k, ::k], "nearest")``; (B,2,H,W)
  for ``fill`` ``"nearest+propagation"``, ``initial_fill(d, net.fill, rgb)``) -> ``depth``
* ``refiner``: ``depth`` (B,1,H,W) metres, ``rgb`` (B,3,H,W) 0..255 -> ``depth``
* ``error_head``: ``rgb`` (B,3,H,W) 0..255, ``mask``, ``fill`` and ``nearest`` (B,1,H,W) metres,
  ``dist`` (B,1,H,W) pixels (``baselines.nearest_fill_distance``) -> ``error`` (B,2,H,W) metres
* ``mixer``: ``fill`` (B,1,H,W) metres; on the mixer's grid ``rgb`` (B,3,h,w) 0..255, ``mask``,
  ``classical`` (B,K-1,h,w) metres, ``dist`` (B,1,h,w) pixels (``pipeline.stages.mixer_inputs``) ->
  ``mixed`` (B,3,H,W): the mixed fill, its expected absolute error and its 90 % bound, metres
* ``sr``: ``rgbd`` (B,4,h,w) normalised, ``base`` (B,4,s*h,s*w) the estimate it corrects
  (``baselines.sr_base``) -> ``rgbd`` (B,4,s*h,s*w)
* ``sr_guided``: ``x`` (B,6,H,W; 7 channels for base joint_bilateral+bicubic), ``mu`` (B,1,1,1)
  from ``models.guided_inputs`` with the network's ``base`` (``models.SR_BASES``, the graph's
  metadata entry ``base``) -> ``depth``
  (B,1,H,W) metres
* ``cascade``: ``depth``, ``rgb``, ``base`` (the completion network's initial fill, as above) -> ``depth``
  (completed, measured pixels kept, refined) and, with a super-resolution net, ``rgbd`` at s
  times the size.

The TorchScript-based exporter is used: it traces these models in about 2 s and the region- and
depth-adaptive convolutions become plain Conv, Mul, Div and Slice nodes that any runtime runs.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from ..core.files import write_bytes_atomic
from .common import to_rgbd
from .super_resolution import sr_input_channels

OPSET = 17


class Cascade(nn.Module):
    """Completion -> measured pixels kept -> refinement (-> super-resolution) as one graph."""

    def __init__(self, completion: nn.Module, refiner: nn.Module, sr: nn.Module | None = None) -> None:
        super().__init__()
        self.completion, self.refiner, self.sr = completion, refiner, sr

    def forward(self, depth: Tensor, rgb: Tensor, base: Tensor):
        mask = (depth > 0).to(depth.dtype)
        colour = (rgb,) if self.completion.takes_rgb else ()
        filled = self.completion(depth, mask, *colour, base)
        filled = torch.where(mask > 0, depth, filled.clamp_min(1e-3))
        refined = self.refiner(filled, rgb)
        refined = torch.where(mask > 0, depth, refined)
        if self.sr is None:
            return refined
        return refined, self.sr(to_rgbd(rgb, refined))


def _example(kind: str, model: nn.Module) -> tuple[tuple[Tensor, ...], list[str], list[str]]:
    h, w = 64, 96
    d = torch.rand(1, 1, h, w) * 4 + 0.5
    m = (torch.rand(1, 1, h, w) > 0.3).float()
    rgb = torch.rand(1, 3, h, w) * 255
    if kind == "completion":
        return (d * m, m, d), ["depth", "mask", "base"], ["depth_out"]
    if kind == "completion_guided":  # a network with step > 1 reads its grid's fill
        k, c = getattr(model, "step", 1), getattr(model, "base_channels", 1)
        return (d * m, m, rgb, d[:, :, ::k, ::k].repeat(1, c, 1, 1)), ["depth", "mask", "rgb", "base"], ["depth_out"]
    if kind == "refiner":
        return (d, rgb), ["depth", "rgb"], ["depth_out"]
    if kind == "error_head":
        return (rgb, m, d, d, torch.rand(1, 1, h, w) * 20), ["rgb", "mask", "fill", "nearest", "dist"], ["error"]
    if kind == "mixer":
        s = model.step
        grid = (1, 1, -(-h // s), -(-w // s))
        classical = d[:, :, ::s, ::s] + 0.1 * torch.randn(1, model.k - 1, *grid[2:])
        return ((rgb[:, :, ::s, ::s], m[:, :, ::s, ::s], d, classical, torch.rand(*grid) * 20),
                ["rgb", "mask", "fill", "classical", "dist"], ["mixed"])
    if kind == "sr_guided":
        x = torch.rand(1, sr_input_channels(model.base), 64, 96)
        return (x, torch.full((1, 1, 1, 1), 2.0)), ["x", "mu"], ["depth_out"]
    if kind == "sr":
        s = model.scale
        return (torch.rand(1, 4, 16, 24), torch.rand(1, 4, 16 * s, 24 * s)), ["rgbd", "base"], ["rgbd_out"]
    if kind == "cascade":
        outs = ["depth_out"] + (["rgbd_out"] if getattr(model, "sr", None) is not None else [])
        k, c = getattr(model.completion, "step", 1), getattr(model.completion, "base_channels", 1)  # base: as for completion_guided
        return (d * m, rgb, d[:, :, ::k, ::k].repeat(1, c, 1, 1)), ["depth", "rgb", "base"], outs
    raise ValueError(f"unknown graph kind {kind!r}")


def export_onnx(kind: str, model: nn.Module, path: str | os.PathLike | None = None) -> bytes:
    """Export ``model`` as graph ``kind`` with dynamic batch, height and width.

    Returns the serialised model; also writes it atomically to ``path`` when given.
    """
    args, in_names, out_names = _example(kind, model)
    axes = {n: {0: "batch", 2: f"{n}_height", 3: f"{n}_width"} for n in in_names + out_names if n != "mu"}
    if "mu" in in_names:
        axes["mu"] = {0: "batch"}
    buf = io.BytesIO()
    model = model.eval()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, args, buf, dynamo=False, input_names=in_names, output_names=out_names,
                          dynamic_axes=axes, opset_version=OPSET)
    data = buf.getvalue()
    if kind == "sr_guided":  # the graph's input depends on the depth it corrects: say which
        import onnx

        proto = onnx.load_from_string(data)
        onnx.helper.set_model_props(proto, {"base": model.base})
        data = proto.SerializeToString()
    if path is not None:

        write_bytes_atomic(Path(path), data)
    return data


def ort_session(kind: str, model: nn.Module):
    """An onnxruntime CPU session of ``export_onnx(kind, model)``, quiet and without busy-waiting
    after a run: spinning threads would take the cores from the next stage (the refiner runs in
    PyTorch), measured 60 ms against 28 ms for complete + refine of the realtime weights."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.add_session_config_entry("session.set_denormal_as_zero", "1")  # latency independent of content
    return ort.InferenceSession(export_onnx(kind, model.cpu()), opts, providers=["CPUExecutionProvider"])
