"""The `drawlab` command line (``pipeline.cli.app``): argument handling on top of every layer."""

from pipeline.cli.app import app, entry

__all__ = ["app", "entry"]
