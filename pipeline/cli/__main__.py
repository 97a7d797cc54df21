"""``python -m pipeline.cli``: the `drawlab` command."""

from pipeline.cli.app import entry

entry()
