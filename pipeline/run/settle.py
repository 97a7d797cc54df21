"""Commands outside a run that change what the report shows leave the next run nothing to do.

``drawlab run`` records the keys of the report it checked (``pipeline.run.plan``); a command
that writes the report (``drawlab report``) records them the same way, and one that stores
rows the report shows (``drawlab forecast``) renews the report under its ``--out`` when one
is there, then records them. Without that the next run found the report's inputs changed,
started Prefect and wrote the same report again.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


def report_written(db: str | None, out: Path) -> None:
    """``drawlab report`` has written ``out/report/`` from ``db``: record it as checked."""
    from pipeline.run.launch import run_url
    from pipeline.run.plan import remember_report

    remember_report(run_url(db), Path(out).resolve())


def renew_report(db: str | None, out: Path, echo: Callable[[str], object] = print) -> None:
    """Rows the report shows have changed: renew the report under ``out`` if there is one
    (unchanged figures are not drawn again) and record it as checked; no report, nothing."""
    from pipeline.publish.report import write_report_if_changed
    from pipeline.run.launch import run_url
    from pipeline.run.plan import remember_report

    out = Path(out).resolve()
    if not (out / "report" / "report.html").exists():
        return
    url = run_url(db)
    status, reason = write_report_if_changed(url, out)
    echo(f"report: {reason}" if status == "skipped" else f"report renewed: {reason}")
    remember_report(url, out)
