"""The package's version (the root package and the command line read it here)."""

__version__ = "0.1.0"
