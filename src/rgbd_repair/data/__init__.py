"""Training data: the shared sources and their splits, hole geometries, augmentations, training pairs, the rendered demo room."""

from .augment import (
    border_band_holes,
    border_sample_holes,
    border_widths,
    completion_holes,
    edge_crop,
    photometric_jitter,
    sensor_jitter,
    zoom_frame,
)
from .holes import (
    HOLE_VARIANTS,
    VALIDATION_VARIANTS,
    HoleGenerator,
    blob_holes,
    border_touching_holes,
    dark_glossy_holes,
    edge_band,
    evaluation_holes,
    far_range_holes,
    fit_mask,
    full_bands,
    grow_hole_map,
    large_holes,
    own_band_holes,
    own_border_bands,
    shadow_band_holes,
    variant_holes,
)
from .pairs import CompletionPairs, GuidedCompletionPairs, GuidedSRPairs, SRPairs, collate
from .sources import (
    COMPLETION_FOLDS,
    COMPLETION_TRAIN,
    SOURCE_KINDS,
    VAL_FRAMES,
    FrameStore,
    MemoryFrame,
    completion_donors,
    completion_frames,
    fold_of,
    guided_sr_frames,
    hole_bank,
    sensor_hole_maps,
    training_frames,
)
from .synthetic import SyntheticFrame, demo_frame, render_room

__all__ = ['completion_holes', 'border_band_holes', 'photometric_jitter', 'border_sample_holes', 'border_widths', 'edge_crop', 'sensor_jitter', 'zoom_frame', 'fit_mask', 'grow_hole_map', 'shadow_band_holes', 'dark_glossy_holes', 'far_range_holes', 'blob_holes', 'HoleGenerator', 'evaluation_holes', 'HOLE_VARIANTS', 'own_border_bands', 'edge_band', 'border_touching_holes', 'own_band_holes', 'full_bands', 'large_holes', 'variant_holes', 'VALIDATION_VARIANTS', 'CompletionPairs', 'SRPairs', 'collate', 'GuidedSRPairs', 'GuidedCompletionPairs', 'VAL_FRAMES', 'training_frames', 'hole_bank', 'FrameStore', 'guided_sr_frames', 'completion_frames', 'completion_donors', 'sensor_hole_maps', 'COMPLETION_TRAIN', 'COMPLETION_FOLDS', 'fold_of', 'SOURCE_KINDS', 'MemoryFrame', 'SyntheticFrame', 'render_room', 'demo_frame']
