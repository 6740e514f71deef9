"""Evaluation: metrics, the test protocols and the unseen-frame yardstick, their reports, the speed bench."""

from .bench import count_gflop, measure_peak_gflops, rss_mb, time_call, worst_case_frames
from .metrics import (
    BORDER_BAND_PX,
    DEPTH_EDGE_PX,
    METRICS,
    border_band,
    depth_edges,
    depth_errors,
    middlebury_disparity_rmse,
    near,
    normalised_mae,
    psnr,
    region_errors,
    rmse_cm_cropped,
    summarise,
)
from .protocols import COMPLETION_SOURCES, SR_SOURCES, evaluate_completion, evaluate_sr, spread_frames, task_sources
from .unseen import evaluate_unseen, unseen_cases

__all__ = ['measure_peak_gflops', 'count_gflop', 'time_call', 'rss_mb', 'worst_case_frames', 'depth_errors', 'region_errors', 'normalised_mae', 'psnr', 'rmse_cm_cropped', 'middlebury_disparity_rmse', 'summarise', 'METRICS', 'BORDER_BAND_PX', 'DEPTH_EDGE_PX', 'border_band', 'depth_edges', 'near', 'evaluate_completion', 'evaluate_sr', 'spread_frames', 'task_sources', 'COMPLETION_SOURCES', 'SR_SOURCES', 'evaluate_unseen', 'unseen_cases']
