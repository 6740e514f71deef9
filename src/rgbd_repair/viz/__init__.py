"""Viewing: preview panels and colour maps, the Rerun log."""

from .preview import colorbar, colorize, depth_panel, error_panel
from .rerun import RerunLog

__all__ = ['colorize', 'colorbar', 'depth_panel', 'error_panel', 'RerunLog']
