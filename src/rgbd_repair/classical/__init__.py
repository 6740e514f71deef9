"""The classical fills and up-samplers: the baselines the networks are measured against, and the fills the networks read."""

from .fills import (
    COMPLETION_BASELINES,
    FILLS,
    GUIDE_LEVELS,
    colorization_fill,
    initial_fill,
    inpaint_ns,
    inpaint_telea,
    ip_basic_fill,
    nearest_fill,
    nearest_fill_distance,
    push_pull,
    realsense_fill,
)
from .propagation import colour_propagation
from .pushpull import push_pull_fill
from .upsampling import SR_BASELINES, guided_filter_upsample, joint_bilateral_upsample, sr_base

__all__ = ['COMPLETION_BASELINES', 'nearest_fill', 'nearest_fill_distance', 'push_pull', 'inpaint_telea', 'inpaint_ns', 'ip_basic_fill', 'colorization_fill', 'initial_fill', 'realsense_fill', 'FILLS', 'GUIDE_LEVELS', 'colour_propagation', 'push_pull_fill', 'SR_BASELINES', 'joint_bilateral_upsample', 'sr_base', 'guided_filter_upsample']
