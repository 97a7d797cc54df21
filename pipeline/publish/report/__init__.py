"""``drawlab report``: the results as one self-contained HTML page and the same in Markdown.

Three layers: ``data`` reads the SQL views through a session into plain rows and
numbers; ``document`` turns them into tables and figures (``pipeline.publish.figures``);
``render`` lays the document out with the Jinja2 templates in ``templates/`` and writes
``report.html``, ``report.md`` and ``figures/*.png``. This module holds the two entry
points: ``write_report_if_changed`` (the pipeline's report step) and ``report_command``
(the CLI). The other names are imported on first use (PEP 562), so a figure worker
process (``figurepool``) imports matplotlib but not the database code.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

__all__ = [
    "PAPER_LENGTH_UNIT", "PAPER_TABLE1", "ReportData", "SchemeReport", "build_report", "in_unit",
    "load_report_data", "paper_values", "read_report_data", "report_code_version", "report_command", "report_key",
    "stored_report_key", "to_html", "to_markdown", "write_report", "write_report_if_changed",
]

_LAZY = {name: "pipeline.publish.report.data" for name in (
    "PAPER_LENGTH_UNIT", "PAPER_TABLE1", "ReportData", "SchemeReport", "in_unit", "load_report_data", "paper_values",
    "read_report_data")}
_LAZY.update({name: "pipeline.publish.report.render" for name in (
    "report_code_version", "report_key", "stored_report_key", "to_html", "to_markdown", "write_report")})


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def build_report(url: str, out_dir: Path, grids_dir: Path | None = None) -> tuple[Path, Path]:
    """Write ``out_dir/report.html`` (self-contained) and ``out_dir/report.md`` (+ ``figures/*.png``)."""
    from pipeline.publish.report.data import read_report_data
    from pipeline.publish.report.render import write_report

    return write_report(read_report_data(url, grids_dir), Path(out_dir))


def write_report_if_changed(url: str, out: Path, force: bool = False) -> tuple[str, str]:
    """The pipeline's report step: ``out/report/`` from the database (grids listed from ``out/grids``).

    Returns ("ran", what was written) or ("skipped", why): an existing report made from the
    same results, inputs and report code (``report_key``) is left alone.
    """
    from pipeline.publish.report.data import read_report_data
    from pipeline.publish.report.render import report_key, stored_report_key, write_report

    out_dir = Path(out) / "report"
    data = read_report_data(url, Path(out) / "grids")
    unchanged = stored_report_key(out_dir / "report.html") == report_key(data) and (out_dir / "report.md").exists()
    if unchanged and not force:
        return "skipped", "results, inputs and report code unchanged"
    html_path, md_path = write_report(data, out_dir)
    n_figures = len(list((out_dir / "figures").glob("*.png")))
    return "ran", f"wrote {html_path} and {md_path} ({n_figures} figures)"


def report_command(out: Path, db: str | None) -> int:
    """CLI entry: the report into ``out/report/`` (grids listed from ``out/grids/``); exit code."""
    from sqlalchemy.exc import SQLAlchemyError

    from pipeline.store.db import display_url, resolve_url

    url = resolve_url(db)
    try:
        html_path, md_path = build_report(url, Path(out) / "report", Path(out) / "grids")
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except SQLAlchemyError as exc:
        print(f"error: report from {display_url(url)} failed: {exc}", file=sys.stderr)
        return 1
    n_figures = len(list((html_path.parent / "figures").glob("*.png")))
    print(f"wrote {html_path} (self-contained)")
    print(f"wrote {md_path} (+ {n_figures} figures in {html_path.parent / 'figures'})")
    return 0
