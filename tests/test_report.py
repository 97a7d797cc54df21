"""`drawlab report`: a self-contained HTML page (checked in a real browser) and the same in Markdown."""

from __future__ import annotations

import base64
import hashlib
import re
import shutil
import struct
import subprocess
import tempfile
from html.parser import HTMLParser

import pytest
from sqlalchemy import text

from pipeline.db import make_engine, upgrade_to_head
from pipeline.report import PAPER_LENGTH_UNIT, build_report, report_command, stored_report_key, write_report_if_changed
from pipeline.simulate import table1_schemes
from tests.labfiles import analysed_database

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def db_path(tmp_path_factory):
    """Two schemes (55/40, 50/40) x 2 repetitions analysed, one refused input and one skipped run step."""
    root = tmp_path_factory.mktemp("report")
    path = analysed_database(root, [table1_schemes()[0], table1_schemes()[4]], extra_paths=[root / "no_such_folder"])
    engine = make_engine(f"sqlite:///{path}")
    with engine.begin() as c:
        c.execute(text("INSERT INTO pipeline_run (run_id, started_at, finished_at, status, code_version) "
                       "VALUES (1, '2024-05-01 10:00:00', '2024-05-01 10:01:00', 'done', 'test-code')"))
        c.execute(text("INSERT INTO run_step (run_id, step, subject, status, reason, seconds) "
                       "VALUES (1, 'analyse', 'D55-W40', 'skipped', 'inputs and code unchanged', 0.01)"))
    engine.dispose()
    return path


@pytest.fixture(scope="module")
def report(db_path, tmp_path_factory):
    """(html path, md path, database sha256 before) of one report."""
    before = hashlib.sha256(db_path.read_bytes()).hexdigest(), db_path.stat().st_mtime_ns
    html_path, md_path = build_report(f"sqlite:///{db_path}", tmp_path_factory.mktemp("out") / "report")
    assert (hashlib.sha256(db_path.read_bytes()).hexdigest(), db_path.stat().st_mtime_ns) == before
    return html_path, md_path


class Collector(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def parse(html: str) -> list[tuple[str, dict]]:
    collector = Collector()
    collector.feed(html)
    return collector.tags


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_report_files_exist_with_figures_beside_the_markdown(report):
    html_path, md_path = report
    assert html_path.name == "report.html" and md_path.name == "report.md" and html_path.parent == md_path.parent
    md = md_path.read_text(encoding="utf-8")
    linked = re.findall(r"!\[[^\]]*\]\((figures/[^)]+\.png)\)", md)
    assert len(linked) == 1 + 2 * 3  # overview + (IEZ, residuals, repeatability) per scheme
    for link in linked:
        assert png_size((md_path.parent / link).read_bytes())[0] > 300


def test_html_is_self_contained(report):
    html = report[0].read_text(encoding="utf-8")
    tags = parse(html)
    names = {tag for tag, _ in tags}
    assert not names & {"link", "script", "iframe", "object", "embed", "base", "video", "audio", "source"}
    for tag, attrs in tags:
        for key in ("src", "href", "srcset", "poster", "action", "data", "background"):
            if key in attrs:
                assert tag == "img" and key == "src" and attrs[key].startswith("data:image/png;base64,"), (tag, key)
    style = "".join(re.findall(r"<style>(.*?)</style>", html, re.S))
    assert style and "url(" not in style and "@import" not in style
    assert not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", html)


def test_every_image_is_a_png_data_uri(report):
    html = report[0].read_text(encoding="utf-8")
    images = [attrs for tag, attrs in parse(html) if tag == "img"]
    assert len(images) == 7
    for attrs in images:
        data = base64.b64decode(attrs["src"].removeprefix("data:image/png;base64,"), validate=True)
        width, height = png_size(data)
        assert width > 300 and height > 200 and attrs.get("alt")


def test_content_table1_residuals_refusals_skips_and_provenance(report, db_path):
    html_text = report[0].read_text(encoding="utf-8")
    md = report[1].read_text(encoding="utf-8")
    engine = make_engine(f"sqlite:///file:{db_path}?mode=ro&uri=true")
    with engine.connect() as c:
        fits = [dict(r._mapping) for r in c.execute(text("SELECT * FROM scheme_fit"))]
        hashes = [r[0] for r in c.execute(text("SELECT content_sha256 FROM test_summary"))]
        codes = {r[0] for r in c.execute(text("SELECT code_version FROM fit_result"))}
    engine.dispose()
    for doc in (html_text, md):
        assert "Table 1" in doc and "55° / 40 cm" in doc and "50° / 40 cm" in doc
        assert "1.427" in doc and "0.663" in doc and "1.418" in doc and "2.640" in doc  # the paper's values
        for fit in fits:
            assert f"{fit['alpha']:.3f}" in doc and f"[{fit['alpha_ci_low']:.3f}, {fit['alpha_ci_high']:.3f}]" in doc
        assert f"read in {PAPER_LENGTH_UNIT}" in doc and "gives no unit" in doc
        assert "no such file or folder" in doc and "no_such_folder" in doc  # the refused input
        assert "inputs and code unchanged" in doc and "analyse" in doc  # the skipped step
        assert all(h in doc for h in hashes) and all(c in doc for c in codes)
        assert "D55-W40" in doc and "repeatability" in doc.lower()


def test_an_empty_database_gives_a_report_that_says_so(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'empty.db'}")
    upgrade_to_head(engine)
    engine.dispose()
    html_path, md_path = build_report(f"sqlite:///{tmp_path / 'empty.db'}", tmp_path / "report")
    assert "No fits stored yet" in md_path.read_text() and "<img" not in html_path.read_text()


def test_report_command_writes_under_out_report(tmp_path, capsys):
    engine = make_engine(f"sqlite:///{tmp_path / 'empty.db'}")
    upgrade_to_head(engine)
    engine.dispose()
    assert report_command(tmp_path, f"sqlite:///{tmp_path / 'empty.db'}") == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'report' / 'report.html'}" in out and "figures" in out
    missing = tmp_path / "missing.db"
    assert report_command(tmp_path, f"sqlite:///{missing}") == 2 and not missing.exists()


def test_the_pipeline_step_skips_an_unchanged_report_and_redoes_a_changed_one(db_path, tmp_path):
    db = tmp_path / "copy.db"
    db.write_bytes(db_path.read_bytes())
    url, out = f"sqlite:///{db}", tmp_path / "out"
    status, reason = write_report_if_changed(url, out)
    html_path = out / "report" / "report.html"
    assert status == "ran" and str(html_path) in reason and stored_report_key(html_path)
    mtime = html_path.stat().st_mtime_ns
    assert write_report_if_changed(url, out) == ("skipped", "results, inputs and report code unchanged")
    assert html_path.stat().st_mtime_ns == mtime
    engine = make_engine(url)
    with engine.begin() as c:  # a new refusal changes what the report shows
        c.execute(text("INSERT INTO refused_input (path, reason, refused_at) VALUES ('x', 'bad', '2024-01-01')"))
    engine.dispose()
    assert write_report_if_changed(url, out)[0] == "ran" and "bad" in html_path.read_text()
    assert not list((out / "report").glob(".*.tmp"))


COUNT_IMAGES = """<script>
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const broken = images.filter(i => !i.complete || i.naturalWidth === 0).length;
  document.title = `IMAGES total=${images.length} broken=${broken}`;
});
</script>"""


def chromium(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
             f"--user-data-dir={profile}", *args],
            capture_output=True, text=True, timeout=timeout, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_a_real_browser_loads_every_figure(report, tmp_path):
    html_path = report[0]
    html_text = html_path.read_text(encoding="utf-8")
    n_images = html_text.count("<img ")
    probe = tmp_path / "probe.html"  # a copy with a counting script; the report itself has none
    probe.write_text(html_text.replace("</body>", COUNT_IMAGES + "\n</body>"), encoding="utf-8")
    result = chromium("--virtual-time-budget=15000", "--dump-dom", probe.as_uri())
    match = re.search(r"<title>IMAGES total=(\d+) broken=(\d+)</title>", result.stdout)
    assert match, f"no result from the page: {result.stderr[-2000:]}"
    assert (int(match.group(1)), int(match.group(2))) == (n_images, 0)

    shot = tmp_path / "report_screenshot.png"
    result = chromium(f"--screenshot={shot}", "--window-size=1280,4000", html_path.as_uri())
    assert shot.exists(), result.stderr[-2000:]
    data = shot.read_bytes()
    assert png_size(data) == (1280, 4000)
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels[..., :3].std() > 0.05  # not a blank page
