"""`drawlab report`: a self-contained HTML page (checked in a real browser) and the same in Markdown."""

from __future__ import annotations

import base64
import hashlib
import os
import re
import shutil
import struct
import subprocess
import tempfile
from html.parser import HTMLParser

import pytest
from sqlalchemy import text

from pipeline.model.synthetic import table1_schemes
from pipeline.publish.report import (
    PAPER_LENGTH_UNIT,
    build_report,
    report_command,
    stored_report_key,
    write_report_if_changed,
)
from pipeline.store.db import make_engine, upgrade_to_head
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
        c.execute(text("INSERT INTO refused_input (path, reason, refused_at) "
                       "VALUES ('<b>odd</b>', 'a <script>alert(1)</script> & more', '2024-05-01 09:00:00')"))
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


def test_content_table1_residuals_refusals_and_provenance(report, db_path):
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
        # a run's skipped steps live in last_run.txt, so an unchanged run leaves the report alone
        assert "inputs and code unchanged" not in doc and "last_run.txt" in doc
        assert all(h in doc for h in hashes) and all(c in doc for c in codes)
        assert "D55-W40" in doc and "repeatability" in doc.lower()


def test_text_from_the_database_is_escaped_not_markup(report):
    html_text = report[0].read_text(encoding="utf-8")
    assert "a &lt;script&gt;alert(1)&lt;/script&gt; &amp; more" in html_text and "&lt;b&gt;odd&lt;/b&gt;" in html_text
    assert "<script" not in html_text and "<b>odd" not in html_text


def test_an_empty_database_gives_a_report_that_says_so(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'empty.db'}")
    upgrade_to_head(engine)
    engine.dispose()
    html_path, md_path = build_report(f"sqlite:///{tmp_path / 'empty.db'}", tmp_path / "report")
    assert "No fits stored yet" in md_path.read_text() and "<img" not in html_path.read_text()


def test_a_refusal_superseded_by_a_later_ingest_of_its_folder_is_not_listed(tmp_path):
    from pipeline.store.ingest import ingest_paths
    from tests.labfiles import write_test_folder

    url = f"sqlite:///{tmp_path / 'lab.db'}"
    engine = make_engine(url)
    upgrade_to_head(engine)
    quiet = lambda _: None  # noqa: E731
    write_test_folder(tmp_path / "batch", "t1", test_id="T1", markers_text="marker_id,x0,z0,step\nA,1,seven,\n")
    write_test_folder(tmp_path / "batch", "t2", test_id="T2", markers_text="marker_id,x0,z0,step\nA,1,nine,\n")
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet, echo_err=quiet)
    write_test_folder(tmp_path / "batch", "t1", test_id="T1")  # T1 fixed, T2 not
    ingest_paths(engine, [tmp_path / "batch"], echo=quiet, echo_err=quiet)
    engine.dispose()
    html_path, md_path = build_report(url, tmp_path / "report")
    for doc in (md_path.read_text(), html_path.read_text()):
        assert "nine" in doc and "seven" not in doc
        assert "1 earlier refusal was superseded by a later ingest" in doc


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


PROBE = """<script>
function decoded(i) {  // naturalWidth comes from the PNG header alone; a cut PNG leaves its last rows undrawn
  const canvas = document.createElement("canvas");
  canvas.width = i.naturalWidth; canvas.height = i.naturalHeight;
  const g = canvas.getContext("2d");
  g.drawImage(i, 0, 0);
  const row = g.getImageData(0, canvas.height - 1, canvas.width, 1).data;  // our figures are opaque
  for (let k = 3; k < row.length; k += 4) if (row[k] !== 255) return false;
  return true;
}
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const broken = images.filter(i => !i.complete || !(i.naturalWidth > 0 && i.naturalHeight > 0) || !decoded(i));
  const clipped = Array.from(document.querySelectorAll(".table-wrap"))
    .filter(w => w.scrollWidth > w.clientWidth + 1)
    .map(w => w.querySelector("th:last-child").textContent.replace(/\\s+/g, "_"));
  document.title = `IMAGES total=${images.length} broken=${broken.length} clipped=${clipped.join(",") || "none"}`;
});
</script>"""
PROBE_RESULT = re.compile(r"<title>IMAGES total=(\d+) broken=(\d+) clipped=(\S+)</title>")


def probe_page(html_text: str, tmp_path, name: str = "probe.html") -> tuple[int, int, str]:
    """(images, images that did not decode or have no size, last headers of tables wider than their box)
    of the page as a 1280 px wide browser window shows it; the report itself carries no script."""
    probe = tmp_path / name
    probe.write_text(html_text.replace("</body>", PROBE + "\n</body>"), encoding="utf-8")
    result = chromium("--virtual-time-budget=15000", "--window-size=1280,4000", "--dump-dom", probe.as_uri())
    match = PROBE_RESULT.search(result.stdout)
    assert match, f"no result from the page: {result.stderr[-2000:]}"
    return int(match.group(1)), int(match.group(2)), match.group(3)


def chromium(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
             f"--user-data-dir={profile}", *args],
            capture_output=True, text=True, timeout=timeout, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_a_real_browser_decodes_every_figure_and_shows_every_column(report, tmp_path):
    html_text = report[0].read_text(encoding="utf-8")
    assert probe_page(html_text, tmp_path) == (html_text.count("<img "), 0, "none")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_the_browser_probe_catches_a_png_cut_to_half_its_base64(report, tmp_path):
    html_text = report[0].read_text(encoding="utf-8")
    start = html_text.index("data:image/png;base64,") + len("data:image/png;base64,")
    end = html_text.index('"', start)
    half = start + (end - start) // 8 * 4  # half the base64, still a whole number of 4-character groups
    cut = html_text[:half] + html_text[end:]
    assert probe_page(cut, tmp_path, "cut.html")[:2] == (html_text.count("<img "), 1)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_a_screenshot_of_the_report_is_not_blank(report, tmp_path):
    shot = tmp_path / "report_screenshot.png"
    result = chromium(f"--screenshot={shot}", "--window-size=1280,4000", report[0].as_uri())
    assert shot.exists(), result.stderr[-2000:]
    assert png_size(shot.read_bytes()) == (1280, 4000)
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels[..., :3].std() > 0.05  # not a blank page


def copy_database(db_path, tmp_path):
    db = tmp_path / "copy.db"
    db.write_bytes(db_path.read_bytes())
    return f"sqlite:///{db}"


def section(md: str, title: str) -> str:
    return md.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def test_agreement_tables_state_every_length_in_one_unit(report, db_path):
    md = report[1].read_text(encoding="utf-8")
    engine = make_engine(f"sqlite:///{db_path}")
    with engine.connect() as c:
        row = dict(c.execute(text("SELECT a.*, f.length_unit FROM iez_agreement a JOIN scheme_fit f ON "
                                  "f.dip_deg = a.dip_deg AND f.ore_width_m = a.ore_width_m AND f.method = a.method "
                                  "WHERE a.mean_distance_m IS NOT NULL ORDER BY a.height_m DESC")).first()._mapping)
    engine.dispose()
    unit = row["length_unit"]
    tables = md.split("### Experimental against theoretical IEZ\n")[1:]
    assert len(tables) == 2
    for table in tables:
        header = table.strip().splitlines()[0]
        assert header.count(f"[{unit}]") == 3 and "[mm]" not in header
    per_unit = 1.0 / {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}[unit]
    assert f"| {row['height_m'] * per_unit:.3f} | {row['n_levels']} | {row['mean_distance_m'] * per_unit:.3f} |" in md


def test_the_iez_figure_draws_both_walls_and_names_the_flow_axis():
    import math

    import numpy as np
    from matplotlib.figure import Figure

    from pipeline.publish.figures import draw_iez

    ax = Figure().add_subplot()
    outline = {"z": np.array([1.0, 3.0]), "x_left": np.array([-1.0, -0.5]), "x_right": np.array([1.0, 2.0])}
    draw_iez(ax, "D55-W40", 55.0, 2.5, "dm", {5.0: outline}, {5.0: outline}, ore_width=4.0)
    texts = [t.get_text() for t in ax.texts] + [t.get_text() for t in ax.get_legend().get_texts()]
    assert "upper flow axis" in texts and not any(t.startswith("∥") for t in texts)
    assert any(t.startswith("hanging wall") for t in texts) and any(t.startswith("footwall") for t in texts)
    walls = {line.get_label(): line.get_xydata() for line in ax.lines if "wall" in line.get_label()}
    hanging, footwall = walls["_hanging wall"], walls["_footwall"]
    cot = 1.0 / math.tan(math.radians(55.0))
    for xy in (hanging, footwall):  # parallel to the upper flow axis, from z_L up
        assert xy[0, 1] == 2.5 and np.diff(xy[:, 0]) / np.diff(xy[:, 1]) == pytest.approx(cot)
    assert footwall[:, 0] - hanging[:, 0] == pytest.approx([4.0, 4.0])  # the ore width, horizontally
    assert (hanging[:, 0] + footwall[:, 0]) / 2 == pytest.approx((hanging[:, 1] - 2.5) * cot)


def test_a_fit_that_is_not_ok_shows_its_status_in_table1_not_numbers(db_path, tmp_path):
    url = copy_database(db_path, tmp_path)
    engine = make_engine(url)
    with engine.begin() as c:
        fit = dict(c.execute(text("SELECT * FROM scheme_fit WHERE dip_deg = 50")).first()._mapping)
        c.execute(text("UPDATE fit_result SET status = 'boundary', message = 'alpha1 at its lower bound' "
                       "WHERE test_pk IS NULL AND is_default = TRUE AND scheme_id = "
                       "(SELECT id FROM scheme WHERE dip_deg = 50)"))
    engine.dispose()
    html_path, md_path = build_report(url, tmp_path / "report")
    table1 = section(md_path.read_text(encoding="utf-8"), "Table 1: fitted parameters beside the paper's")
    row = next(line for line in table1.splitlines() if line.startswith("| **50° / 40 cm**"))
    assert "status boundary: alpha1 at its lower bound" in row
    assert f"{fit['alpha']:.3f}" not in row and f"{fit['f']:.3f}" not in row
    assert row.count("|") == table1.strip().splitlines()[0].count("|")  # the status spans the parameter columns
    lines = table1.splitlines()
    paper_row = lines[lines.index(row) + 1]
    assert "paper, Table 1" in paper_row and "1.418" in paper_row and not {"✓", "✗"} & set(paper_row)
    assert 'colspan="9"' in html_path.read_text(encoding="utf-8")


def test_ingest_warnings_and_suspect_markers_have_sections_with_an_empty_state(db_path, tmp_path):
    url = copy_database(db_path, tmp_path)
    md = build_report(url, tmp_path / "empty")[1].read_text(encoding="utf-8")
    assert section(md, "Ingest warnings").strip() == "No test raised a warning."
    assert section(md, "Suspect markers").strip() == "No marker looks misread or lost."
    engine = make_engine(url)
    with engine.begin() as c:
        test_pk = c.execute(text("SELECT id FROM test WHERE test_id = 'D55-W40-R1'")).scalar_one()
        fit_id = c.execute(text("SELECT fr.id FROM fit_result fr JOIN scheme s ON s.id = fr.scheme_id "
                                "WHERE s.dip_deg = 55 AND fr.test_pk IS NULL AND fr.is_default = TRUE")).scalar_one()
        c.execute(text("INSERT INTO ingest_warning (test_pk, kind, file, line, field, message, created_at) VALUES "
                       f"({test_pk}, 'implausible', 'markers.csv', 17, 'z0', 'z0 of 5 m is above the model', "
                       "'2024-05-01 10:00:00')"))
        c.execute(text("INSERT INTO suspect_marker_row (fit_id, test_pk, marker_id, kind, recorded_step, "
                       f"expected_step_low, expected_step_high, probability) VALUES ({fit_id}, {test_pk}, "
                       "'L03-M07', 'misread', 4, 31, 40, 0.987)"))
    engine.dispose()
    md = build_report(url, tmp_path / "full")[1].read_text(encoding="utf-8")
    warnings, suspects = section(md, "Ingest warnings"), section(md, "Suspect markers")
    assert warnings.strip().splitlines()[0] == "| scheme | test_id | kind | file | line | field | message |"
    assert "| D55-W40 | D55-W40-R1 | implausible | markers.csv | 17 | z0 | z0 of 5 m is above the model |" in warnings
    assert "| D55-W40 | D55-W40-R1 | L03-M07 | misread | 4 | 31 | 40 | 0.987 |" in suspects
    assert "test_warning; 1 in all" in warnings and "suspect_marker; 1 in all" in suspects


def test_long_lists_say_how_many_rows_they_leave_out(db_path, tmp_path):
    url = copy_database(db_path, tmp_path)
    engine = make_engine(url)
    with engine.begin() as c:
        test_pk = c.execute(text("SELECT id FROM test WHERE test_id = 'D55-W40-R1'")).scalar_one()
        for line in range(2, 62):
            c.execute(text("INSERT INTO ingest_warning (test_pk, kind, file, line, field, message, created_at) "
                           f"VALUES ({test_pk}, 'implausible', 'markers.csv', {line}, 'z0', 'odd', '2024-05-01')"))
    engine.dispose()
    html_path, md_path = build_report(url, tmp_path / "report")
    warnings = section(md_path.read_text(encoding="utf-8"), "Ingest warnings")
    assert "60 in all, the first 50 shown" in warnings and warnings.count("| odd |") == 50
    assert "<b>60</b><span>ingest warnings</span>" in html_path.read_text(encoding="utf-8")


def test_the_report_reads_sqlite_and_postgresql_alike_and_writes_nothing(db_url, tmp_path):
    from pipeline.labfiles.simulated import simulate_batch
    from pipeline.store.analysis import analyse_database
    from pipeline.store.ingest import ingest_paths

    simulate_batch(tmp_path / "batch", [table1_schemes()[4]], repetitions=2, seed=3)
    engine = make_engine(db_url)
    upgrade_to_head(engine)
    ingest_paths(engine, [tmp_path / "batch"], echo=lambda _: None, echo_err=lambda _: None)
    analyse_database(engine, echo=lambda _: None)
    count = "SELECT (SELECT COUNT(*) FROM fit_result) + (SELECT COUNT(*) FROM test) + (SELECT COUNT(*) FROM run_step)"
    with engine.connect() as c:
        before = c.execute(text(count)).scalar_one()
    html_path, md_path = build_report(db_url, tmp_path / "report")
    with engine.connect() as c:
        assert c.execute(text(count)).scalar_one() == before
    engine.dispose()
    md = md_path.read_text(encoding="utf-8")
    assert "| **50° / 40 cm** | drawlab (robust, pooled) |" in md and "1.418" in md
    assert section(md, "Ingest warnings").strip() == "No test raised a warning."
    assert "D50-W40: dip 50°, ore width 40 cm" in md and html_path.read_text(encoding="utf-8").count("<img ") == 4


def test_a_changed_scheme_redraws_only_its_own_figures_and_the_overview(db_path, tmp_path):
    import dataclasses

    from pipeline.publish.report import read_report_data, write_report
    from pipeline.publish.report.render import FIGURE_CACHE

    out = tmp_path / "report"
    data = read_report_data(f"sqlite:///{db_path}")
    write_report(data, out)
    cache = out / FIGURE_CACHE
    first = {p.name: p.stat().st_mtime_ns for p in cache.glob("*.png")}
    figures = {p.name: p.read_bytes() for p in (out / "figures").glob("*.png")}
    assert len(first) == len(figures) == 7  # overview, and iez, residuals, repeatability per scheme

    def stats():  # a file left alone keeps its inode and mtime (rsync, make and file watchers see no change)
        return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "figures").glob("*.png")} | {
            p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in (out / "report.md", out / "report.html")}

    for path in [*(out / "figures").glob("*.png"), out / "report.md", out / "report.html"]:
        os.utime(path, ns=(10**18, 10**18))  # a time no write here gives
    written = stats()
    write_report(data, out)  # the same content: every figure from the cache, none drawn
    assert {p.name: p.stat().st_mtime_ns for p in cache.glob("*.png")} == first
    assert stats() == written  # not a file rewritten

    changed = data.schemes[1]
    fit = {**changed.fit, **{k: changed.fit[k] * 1.02 for k in ("alpha", "alpha_ci_low", "alpha_ci_high")}}
    data.schemes[1] = dataclasses.replace(changed, fit=fit)
    write_report(data, out)
    after = {p.name: p.read_bytes() for p in (out / "figures").glob("*.png")}
    redrawn = {name for name in after if after[name] != figures[name]}
    assert redrawn and all(name.endswith(f"_{changed.label}.png") or name == "overview.png" for name in redrawn)
    assert "overview.png" in redrawn and f"iez_{changed.label}.png" in redrawn, redrawn
    assert len(list(cache.glob("*.png"))) == 7  # the replaced entries were pruned
    now = stats()
    assert {name for name in now if now[name] != written[name]} == redrawn | {"report.md", "report.html"}
