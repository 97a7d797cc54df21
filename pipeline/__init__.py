"""drawlab: the reference pipeline for gravity-flow draw experiments."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("drawlab")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"
