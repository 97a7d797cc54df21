"""Commands outside a run that change what the report shows leave the next run nothing to do.

``drawlab run`` records the keys of the report it checked (``pipeline.run.plan``); a command
that writes the report (``drawlab report``) records them the same way, and one that stores
rows the report shows (``drawlab forecast``) renews the report under its ``--out`` when that
report was up to date with the same database before, then records it. Without that the
next run found the report's inputs changed, started Prefect and wrote the same report again.
A report of another database, or one already out of date, is left for the next run.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


def report_written(db: str | None, out: Path) -> None:
    """``drawlab report`` has written ``out/report/`` from ``db``: record it as checked."""
    from pipeline.run.launch import run_url
    from pipeline.run.plan import remember_report

    remember_report(run_url(db), Path(out).resolve())


def report_is_current(db: str | None, out: Path) -> bool:
    """Whether the report under ``out`` is recorded as checked against ``db`` as it is now."""
    from pipeline.run.launch import run_url
    from pipeline.run.plan import read_verified, report_verify_key
    from pipeline.store.readonly import open_reader, shown_url

    out = Path(out).resolve()
    recorded = read_verified(out).get("report")
    if recorded is None:
        return False
    url = run_url(db)
    try:
        with open_reader(url) as reader:
            return recorded == report_verify_key(reader, out, shown_url(url))
    except FileNotFoundError:  # no database yet
        return False


def renew_report(db: str | None, out: Path, echo: Callable[[str], object] = print) -> None:
    """Rows the report shows have changed: renew the report under ``out`` (unchanged figures
    are not drawn again) and record it as checked."""
    from pipeline.publish.report import write_report_if_changed
    from pipeline.run.launch import run_url
    from pipeline.run.plan import remember_report

    out = Path(out).resolve()
    url = run_url(db)
    status, reason = write_report_if_changed(url, out)
    echo(f"report: {reason}" if status == "skipped" else f"report renewed: {reason}")
    remember_report(url, out)
