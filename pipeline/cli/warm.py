"""The warm runner's process (started by `drawlab server start`): the CLI, imported once.

``pipeline.run.warm.runner.serve`` does the work; this module gives it what only the top
layer knows: what a run imports (``preload``) and the `drawlab` console script each forked
child becomes (``pipeline.cli.app.entry``). It is run by ``pipeline.run.warm.protocol.RUNNER_BOOT``
with the server's home, its API URL, and the code key and stamp taken before this process
started (so before it imported anything of drawlab).
"""

from __future__ import annotations

import sys
from pathlib import Path


def preload() -> None:
    """Import what a run imports, once (before any fork), in a run's order: ``pipeline.run.flows``
    first, as it sets Prefect's environment before Prefect is imported."""
    import pipeline.cli  # noqa: F401
    import pipeline.run.flows

    pipeline.run.flows.import_engines()
    import alembic.command  # noqa: F401

    import pipeline.publish.figures  # noqa: F401
    import pipeline.publish.report.render  # noqa: F401
    import pipeline.store.analysis  # noqa: F401
    import pipeline.store.grids  # noqa: F401


if __name__ == "__main__":
    from pipeline.cli.app import entry
    from pipeline.run.warm.runner import serve

    home, api_url, key, stamp = sys.argv[1:5]
    serve(Path(home), api_url, key=key, stamp=stamp, boot_path=globals().get("BOOT_SYS_PATH", sys.path),
          preload=preload, entry=entry)
