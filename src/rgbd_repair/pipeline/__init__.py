"""The repair pipeline: stages, the Repairer and its options, the error bound's calibration, temporal repair, one frame's files, folder mode, the Ray engine, sequences."""

from .calibration import apply_bound_calibration, fit_bound_calibration
from .folder import FolderSummary, FrameWorker, folder_pairs, repair_folder
from .frames import FrameJob, repair_frame_files, write_mask
from .options import RepairOptions, build_repairer, input_depth_format
from .ray_engine import MANIFEST_NAME, BatchSummary, read_manifest, repair_dataset, run_dataset, verify_record
from .repairer import Repairer, RepairResult
from .sequence import fuse_recording, repair_recording
from .stages import (
    COMPLETION_REFERENCE,
    COMPLETION_STEPS,
    Completion,
    Fill,
    SuperResolution,
    Upsampled,
    completion_step,
    nchw,
)
from .temporal import TemporalRepairer

__all__ = ['apply_bound_calibration', 'fit_bound_calibration', 'FolderSummary', 'FrameWorker', 'folder_pairs', 'repair_folder', 'FrameJob', 'repair_frame_files', 'write_mask', 'RepairOptions', 'build_repairer', 'input_depth_format', 'MANIFEST_NAME', 'BatchSummary', 'repair_dataset', 'read_manifest', 'verify_record', 'run_dataset', 'RepairResult', 'Repairer', 'repair_recording', 'fuse_recording', 'COMPLETION_REFERENCE', 'COMPLETION_STEPS', 'Completion', 'Fill', 'SuperResolution', 'Upsampled', 'completion_step', 'nchw', 'TemporalRepairer']
