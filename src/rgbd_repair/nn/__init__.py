"""The networks: adaptive-convolution operators, one module per network family, the shipped weights' registry, ONNX export."""

from .common import DEPTH_SCALE_M, count_parameters, from_rgbd, to_rgbd
from .completion import CompletionNet, GuidedCompletion, Refiner
from .error_head import ErrorHead
from .export import OPSET, Cascade, export_onnx, ort_session
from .factory import build_model
from .mixer import FillMixer
from .ops import (
    DEFAULT_DEPTH_THRESHOLD,
    EPS,
    DepthAdaptiveConv2d,
    JointBilateralFilter,
    RegionAdaptiveConv2d,
    depth_adaptive_conv2d,
    depth_adaptive_masks,
    joint_bilateral_filter,
    region_adaptive_conv2d,
)
from .super_resolution import (
    SR_BASES,
    FastGuidedSR,
    GuidedSR,
    SuperResolutionNet,
    corrected_base,
    guided_inputs,
    sr_input_channels,
    sr_seen_channels,
)
from .weights import (
    WEIGHTS_DIR,
    WeightFile,
    WeightSet,
    folder_modules,
    get_weight_set,
    load_module,
    parse_sr_key,
    registry,
    sha256_of,
    sr_key,
)

__all__ = ['DEPTH_SCALE_M', 'to_rgbd', 'from_rgbd', 'count_parameters', 'CompletionNet', 'Refiner', 'GuidedCompletion', 'ErrorHead', 'FillMixer', 'Cascade', 'export_onnx', 'ort_session', 'OPSET', 'build_model', 'EPS', 'DEFAULT_DEPTH_THRESHOLD', 'region_adaptive_conv2d', 'RegionAdaptiveConv2d', 'depth_adaptive_masks', 'depth_adaptive_conv2d', 'DepthAdaptiveConv2d', 'joint_bilateral_filter', 'JointBilateralFilter', 'SuperResolutionNet', 'FastGuidedSR', 'GuidedSR', 'guided_inputs', 'corrected_base', 'sr_input_channels', 'sr_seen_channels', 'SR_BASES', 'WEIGHTS_DIR', 'WeightFile', 'WeightSet', 'registry', 'get_weight_set', 'load_module', 'sha256_of', 'sr_key', 'parse_sr_key', 'folder_modules']
