"""The ``rgbd-repair`` command line (``rgbd-repair COMMAND --help``): one thin module per command
group that parses its options and calls the library's typed functions."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
