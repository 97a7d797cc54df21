"""The report's document rendered with Jinja2 (HTML with autoescape, Markdown) and written to disk.

``report.html`` is self-contained: inline CSS, figures as base64 PNG data URIs, no
external resource. ``report.md`` links the same figures as PNG files in ``figures/``.
Files are written through a temporary file and a rename, figures first, the HTML (which
carries the report key) last, and only those whose bytes changed (a run that changes one
scheme leaves the other schemes' figure files as they were: same inode, same mtime). The figures the cache misses are all drawn before anything
is rendered (``figurecache``, ``figurepool``: in worker processes when there are enough).
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from pathlib import Path

import jinja2
import numpy as np

from pipeline import __version__
from pipeline.core.provenance import report_sources
from pipeline.core.tempfiles import write_if_changed
from pipeline.publish.report.data import ReportData
from pipeline.publish.report.document import Document, build_document
from pipeline.publish.report.figurecache import figure_cache, png_of

TEMPLATES = Path(__file__).with_name("templates")
FIGURE_CACHE = ".figure-cache"  # under the report's folder: PNGs by content key


def _md_cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _environment(autoescape: bool) -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=autoescape,
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    env.filters["b64"] = lambda data: base64.b64encode(data).decode("ascii")
    env.filters["mdcell"] = _md_cell
    return env


_HTML = _environment(autoescape=True)
_MARKDOWN = _environment(autoescape=False)


def to_html(doc: Document, title: str = "drawlab report", key: str | None = None) -> str:
    """A self-contained HTML page (autoescaped: text from the database is never markup)."""
    return _HTML.get_template("report.html.j2").render(doc=doc, title=title, key=key)


def to_markdown(doc: Document, figures_dir: str = "figures") -> str:
    """The same document as Markdown; figures referenced as ``figures_dir/NAME``."""
    text = _MARKDOWN.get_template("report.md.j2").render(doc=doc, figures_dir=figures_dir)
    return re.sub(r"\n{3,}", "\n\n", text).strip() + "\n"


def report_code_version() -> str:
    """drawlab's version plus a digest of the code and templates that draw and render the report."""
    from importlib.metadata import version  # not matplotlib itself: a second of imports

    digest = hashlib.sha256(version("matplotlib").encode() + jinja2.__version__.encode())
    for source in report_sources():
        digest.update(source.name.encode() + source.read_bytes())
    return f"{__version__}+{digest.hexdigest()[:12]}"


def report_key(data: ReportData) -> str:
    """SHA-256 of everything the report shows, but not of times that change on every run
    (generation time, how often a refusal repeated); run-specific facts are not in the
    report at all (``last_run.txt``)."""
    content = dict(
        code=report_code_version(), database=data.database,
        schemes=[dict(fit=s.fit, repetitions=s.repetitions, agreement=s.agreement) for s in data.schemes],
        tests=data.tests, code_versions=data.code_versions, grids=[p.name for p in data.grid_files],
        refused=sorted({json.dumps([r[k] for k in ("test_id", "path", "file", "line", "field", "reason")], default=str)
                        for r in data.refused}),
        warnings=data.warnings, suspects=data.suspects, counts=data.counts,
        forecasts=[{**{k: v for k, v in r.items() if k != "curve"},
                    "curve": hashlib.sha256(np.concatenate(list(r["curve"].values())).tobytes()).hexdigest()}
                   for r in data.forecasts or []],
    )
    if any(s.design for s in data.schemes):  # drawlab design's rows (absent: the key of older reports)
        content["design"] = [s.design for s in data.schemes]
    if data.stopes:  # drawlab stope's rows (absent: the key of older reports)
        content["stopes"] = data.stopes
    return hashlib.sha256(json.dumps(content, default=str, sort_keys=True).encode()).hexdigest()


_KEY_META = re.compile(r'<meta name="drawlab-report-key" content="([0-9a-f]{64})">')


def stored_report_key(html_path: Path) -> str | None:
    """The key an existing report.html was made from (None: no report, or not one of ours)."""
    try:
        with open(html_path, encoding="utf-8") as f:
            head = f.read(4096)
    except OSError:
        return None
    match = _KEY_META.search(head)
    return match.group(1) if match else None


def write_report(data: ReportData, out_dir: Path) -> tuple[Path, Path]:
    """Render ``data`` into ``out_dir``: figures first, then report.md, then report.html (with its key)."""
    out_dir = Path(out_dir)
    with figure_cache(out_dir / FIGURE_CACHE):  # unchanged figures are not drawn again
        doc = build_document(data)
    # the block's end drew the figures the cache missed (in worker processes when there are enough)
    images = doc.images()
    for image in images:
        image.png = png_of(image.png)
    figures_dir = out_dir / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    names = {image.name for image in images}
    for stale in figures_dir.glob("*.png"):  # figures of an earlier report that this one has not
        if stale.name not in names:
            stale.unlink()
    for image in images:
        write_if_changed(figures_dir / image.name, image.png)
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_if_changed(md_path, to_markdown(doc))
    write_if_changed(html_path, to_html(doc, key=report_key(data)))
    return html_path, md_path
