"""``drawlab report``: the results as one self-contained HTML page and the same in Markdown.

``build_report`` reads the database read-only (``pipeline.query.read_only_engine``),
draws the figures (``pipeline.figures``) and renders one list of blocks twice: into
``report.html`` (inline CSS, figures as base64 PNG data URIs, no external resource) and
``report.md`` (figures as PNG files in ``figures/`` beside it).

Units: model lengths in the fits' length unit (``fit_result.length_unit``, default dm);
the paper's Table 1 states no unit and is read in dm (``PAPER_LENGTH_UNIT``, the reading
the sample data assume, see sample_data/README.md); our values are shown in that unit too.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline import __version__
from pipeline import figures as fg
from pipeline.db import display_url, resolve_url
from pipeline.fits.observations import LENGTH_UNITS_M

PAPER_LENGTH_UNIT = "dm"
#: Table 1 of Zhang, Tao & Zhu (shared/table1.csv): dip_deg, width_cm, alpha, beta, r_a, alpha1, beta1, f, r_b
PAPER_TABLE1 = (
    (55, 40, 1.427, 0.663, 0.955, 0.420, 1.027, 3.40, 0.989),
    (55, 32, 1.039, 2.494, 0.947, 0.481, 0.982, 3.59, 0.969),
    (55, 24, 1.151, 1.523, 0.935, 0.326, 0.974, 3.51, 0.973),
    (55, 16, 0.685, 5.761, 0.990, 0.234, 0.955, 3.02, 0.993),
    (50, 40, 1.418, 0.683, 0.952, 0.479, 0.969, 2.64, 0.955),
    (45, 40, 1.334, 0.960, 0.910, 0.468, 0.864, 2.92, 0.964),
)
LIST_LIMIT = 50  # rows of refused inputs / skipped steps shown


def paper_values(dip_deg: float, ore_width_m: float) -> dict | None:
    """The paper's Table 1 row for a scheme (lengths read in dm), or None."""
    for d, w, a, b, ra, a1, b1, f, rb in PAPER_TABLE1:
        if math.isclose(d, dip_deg) and math.isclose(w / 100.0, ore_width_m):
            return dict(alpha=a, beta=b, r_a=ra, alpha1=a1, beta1=b1, f=f, r_b=rb)
    return None


def in_unit(fit: dict, unit: str) -> dict:
    """A fit row with z_L and beta/beta1 (values and interval bounds) converted to ``unit``."""
    factor = LENGTH_UNITS_M[fit["length_unit"]] / LENGTH_UNITS_M[unit]
    if factor == 1.0:
        return dict(fit)
    out = dict(fit, length_unit=unit)
    for key in ("z_l", "z_l_low", "z_l_high"):
        out[key] = None if fit.get(key) is None else fit[key] * factor
    for beta, alpha in (("beta", "alpha"), ("beta1", "alpha1")):
        if fit.get(alpha) is None:
            continue
        for stat in ("", "_se", "_ci_low", "_ci_high"):
            if fit.get(beta + stat) is not None:
                out[beta + stat] = fit[beta + stat] * factor ** (2.0 - fit[alpha])
    return out


# --- the data -----------------------------------------------------------------------

@dataclass
class SchemeReport:
    label: str
    dip_deg: float
    ore_width_m: float
    fit: dict  # scheme_fit row (default method, pooled), lengths in fit["length_unit"]
    repetitions: list[dict]
    paper: dict | None
    experimental: dict[float, dict] = field(default_factory=dict)  # height -> z, x_left, x_right [unit]
    theoretical: dict[float, dict] = field(default_factory=dict)
    residuals: dict | None = None  # level, observed, fitted arrays
    agreement: list[dict] = field(default_factory=list)

    @property
    def unit(self) -> str:
        return self.fit["length_unit"]

    @property
    def usable(self) -> bool:
        return self.fit["status"] != "failed" and self.fit["alpha"] is not None


@dataclass
class ReportData:
    database: str
    schemes: list[SchemeReport]
    tests: list[dict]
    refused: list[dict]
    skipped: list[dict]
    runs: list[dict]
    code_versions: list[dict]
    grid_files: list[Path]
    generated_at: str


def _rows(engine, sql: str) -> list[dict]:
    from pipeline.query import read_only_rows

    columns, rows = read_only_rows(engine, sql)
    return [dict(zip(columns, row)) for row in rows]


def _boundaries(points: list[dict], unit: str) -> dict[float, dict]:
    per_m = 1.0 / LENGTH_UNITS_M[unit]
    out: dict[float, dict] = {}
    for p in points:
        h = round(p["height_m"] * per_m, 9)
        entry = out.setdefault(h, {"z": [], "x_left": [], "x_right": []})
        entry["z"].append(p["z_m"] * per_m)
        entry["x_left"].append(p["x_left_m"] * per_m)
        entry["x_right"].append(p["x_right_m"] * per_m)
    return {h: {k: np.asarray(v) for k, v in e.items()} for h, e in out.items()}


def _residuals(session, scheme_id: int, fit: dict) -> dict:
    """Observed ln(step midpoint) of drawn markers and the fitted ln Q0, in the fit's unit."""
    from pipeline.analysis import load_scheme
    from pipeline.theory import TwoZoneParams, log_discharge

    data = load_scheme(session, scheme_id, fit["length_unit"])
    obs = data.observations
    params = TwoZoneParams(fit["alpha"], fit["beta"], fit["alpha1"], fit["beta1"], fit["f"], fit["z_l"],
                           data.dip_deg)
    drawn = obs.drawn
    return dict(level=obs.z[drawn], observed=obs.ln_midpoint()[drawn],
                fitted=log_discharge(obs.x[drawn], obs.z[drawn], params))


def _same_scheme(row: dict, fit: dict) -> bool:
    return math.isclose(row["dip_deg"], fit["dip_deg"]) and math.isclose(row["ore_width_m"], fit["ore_width_m"])


def load_report_data(url: str, grids_dir: Path | None = None) -> ReportData:
    """Everything the report shows, read in read-only transactions."""
    from sqlalchemy.orm import Session

    from pipeline.query import read_only_engine

    engine = read_only_engine(url)
    try:
        fits = _rows(engine, "SELECT * FROM scheme_fit ORDER BY dip_deg DESC, ore_width_m DESC")
        per_rep = _rows(engine, "SELECT * FROM scheme_fit_all WHERE test_id IS NOT NULL ORDER BY repetition, test_id")
        points = _rows(engine, "SELECT * FROM iez_point WHERE test_id IS NULL ORDER BY height_m, z_m")
        agreement = _rows(engine, "SELECT * FROM iez_agreement ORDER BY height_m")
        ids = {(r["dip_deg"], r["ore_width_m"]): r["id"] for r in _rows(engine, "SELECT * FROM scheme")}
        schemes = []
        with Session(engine) as session:
            for fit in fits:
                label = f"D{fit['dip_deg']:g}-W{fit['ore_width_m'] * 100:g}"
                mine = [p for p in points if _same_scheme(p, fit)]
                scheme = SchemeReport(
                    label, fit["dip_deg"], fit["ore_width_m"], fit,
                    [r for r in per_rep if _same_scheme(r, fit) and r["method"] == fit["method"]],
                    paper_values(fit["dip_deg"], fit["ore_width_m"]),
                    _boundaries([p for p in mine if p["source"] == "experimental"], fit["length_unit"]),
                    _boundaries([p for p in mine if p["source"] == "theoretical" and p["method"] == fit["method"]],
                                fit["length_unit"]),
                    agreement=[a for a in agreement if _same_scheme(a, fit) and a["method"] == fit["method"]],
                )
                if scheme.usable and (fit["dip_deg"], fit["ore_width_m"]) in ids:
                    scheme.residuals = _residuals(session, ids[(fit["dip_deg"], fit["ore_width_m"])], fit)
                schemes.append(scheme)
        data = ReportData(
            database=display_url(url), schemes=schemes,
            tests=_rows(engine, "SELECT * FROM test_summary ORDER BY dip_deg DESC, ore_width_m DESC, repetition"),
            refused=_rows(engine, "SELECT test_id, path, file, line, field, reason, "
                                  "MAX(refused_at) AS last_refused_at, "
                                  "COUNT(*) AS times FROM refused_input GROUP BY test_id, path, file, line, field, "
                                  f"reason ORDER BY MAX(refused_at) DESC LIMIT {LIST_LIMIT}"),
            skipped=_rows(engine, "SELECT s.run_id, s.step, s.subject, s.reason FROM run_step s "
                                  "WHERE s.status = 'skipped' AND s.run_id = (SELECT MAX(run_id) FROM run_step) "
                                  "ORDER BY s.id"),
            runs=_rows(engine, "SELECT * FROM pipeline_run ORDER BY started_at DESC LIMIT 5"),
            code_versions=_rows(engine, "SELECT code_version, COUNT(*) AS fits, MIN(created_at) AS first_fit, "
                                        "MAX(created_at) AS last_fit FROM scheme_fit_all GROUP BY code_version "
                                        "ORDER BY MAX(created_at) DESC"),
            grid_files=sorted(Path(grids_dir).glob("*.nc")) if grids_dir and Path(grids_dir).is_dir() else [],
            generated_at=dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        )
    finally:
        engine.dispose()
    return data


# --- blocks: one document, rendered as HTML and as Markdown ---------------------------

@dataclass
class Heading:
    level: int
    text: str


@dataclass
class Para:
    text: str
    kind: str = "p"  # p | note | facts


@dataclass
class Cell:
    text: str
    sub: str = ""  # secondary text (an interval), shown smaller
    css: str = ""  # in | out | head


@dataclass
class Table:
    columns: list[str]
    rows: list[list[Cell | str]]
    caption: str = ""
    css: str = ""


@dataclass
class Image:
    name: str  # file name in figures/
    caption: str
    png: bytes
    css: str = "wide"  # wide | square


@dataclass
class Row:
    columns: list[list]  # blocks side by side in HTML, one after the other in Markdown


@dataclass
class Cards:
    items: list[tuple[str, str]]  # (number, label)


def _fmt(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    if isinstance(value, (dt.datetime, dt.date)):
        return value.isoformat(sep=" ", timespec="seconds") if isinstance(value, dt.datetime) else value.isoformat()
    return str(value)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


TABLE1_PARAMETERS = ("z_l", "alpha", "beta", "r_a", "alpha1", "beta1", "f", "r_b", "sigma")


def table1_blocks(schemes: list[SchemeReport]) -> list:
    unit = PAPER_LENGTH_UNIT
    columns = ["scheme", "source"] + [
        fg.SYMBOLS.get(n, {"r_a": "r_A", "r_b": "r_B"}.get(n, n)) + (f" [{fg.parameter_unit(n, unit)}]"
                                                                   if fg.parameter_unit(n, unit) else "")
        for n in TABLE1_PARAMETERS]
    rows = []
    units = sorted({s.unit for s in schemes})
    for s in schemes:
        ours = in_unit(s.fit, unit)
        scheme = f"{s.dip_deg:g}° / {s.ore_width_m * 100:g} cm"
        row = [Cell(scheme, css="head"), Cell(f"drawlab ({s.fit['method']}, pooled)")]
        for name in TABLE1_PARAMETERS:
            lo, hi = (ours.get(f"{name}_low"), ours.get(f"{name}_high")) if name == "z_l" else (
                ours.get(f"{name}_ci_low"), ours.get(f"{name}_ci_high"))
            sub = f"[{_fmt(lo)}, {_fmt(hi)}]" if lo is not None and hi is not None else ""
            if name == "z_l":
                sub = sub or ("recorded" if ours.get("z_l_source") == "given" else "")
            row.append(Cell(_fmt(ours.get(name)), sub))
        rows.append(row)
        paper_row = [Cell("", css="head"), Cell("paper, Table 1")]
        for name in TABLE1_PARAMETERS:
            value = (s.paper or {}).get(name)
            lo, hi = ours.get(f"{name}_ci_low"), ours.get(f"{name}_ci_high")
            if value is None:
                paper_row.append(Cell("–"))
            elif lo is not None and hi is not None:
                inside = lo <= value <= hi
                paper_row.append(Cell(f"{_fmt(value)} {'✓' if inside else '✗'}", css="in" if inside else "out"))
            else:
                paper_row.append(Cell(_fmt(value)))
        rows.append(paper_row)
    return [
        Heading(2, "Table 1: fitted parameters beside the paper's"),
        Table(columns, rows, "Our value with its 95 % interval in brackets; the paper's value below it, "
                             "✓ when it lies inside our 95 % interval, ✗ when not.", "table1"),
        Para(f"Lengths: our fits are in {', '.join(units) or '–'} (the length unit of each fit); the table states "
             f"every length-bearing parameter in {unit}. The paper gives no unit for its parameters: its values "
             f"are read in {unit}, the reading the sample data assume (sample_data/README.md, THEORY.md). "
             "f, α, α₁ and r are pure numbers. z_L: the paper gives none; ours is the mean of the tests' recorded "
             "z_demarcation ('recorded') or estimated from the markers (with its 95 % profile interval). "
             "σ: scatter of ln discharge.", "note"),
    ]


def dense_outline(stored: dict, height: float, fit: dict, dip_deg: float, n: int = 160) -> dict:
    """A stored theoretical IEZ outline (at the marker levels) with the same model between them.

    The fit's IEZ is evaluated at ``n`` more levels up to ``height`` [fit unit], so the line
    is smooth and passes through every stored point.
    """
    from pipeline.theory import TwoZoneParams, iez_outline

    params = TwoZoneParams(fit["alpha"], fit["beta"], fit["alpha1"], fit["beta1"], fit["f"], fit["z_l"], dip_deg)
    z = np.union1d(np.linspace(0.0, height, n + 1)[1:], height * np.geomspace(1e-6, 0.05, 30))  # closes at 0
    left, right = iez_outline(height, z, params)
    keep = np.isfinite(left) & np.isfinite(right)
    z_all = np.concatenate([stored["z"], z[keep]])
    order = np.argsort(z_all, kind="stable")
    return {"z": z_all[order], "x_left": np.concatenate([stored["x_left"], left[keep]])[order],
            "x_right": np.concatenate([stored["x_right"], right[keep]])[order]}


def scheme_blocks(s: SchemeReport) -> list:
    fit, unit = s.fit, s.unit
    title = f"{s.label}: dip {s.dip_deg:g}°, ore width {s.ore_width_m * 100:g} cm"
    blocks: list = [Heading(2, title)]
    facts = (f"fit {fit['method']} (pooled over {fit['n_tests']} tests, {fit['n_markers']} markers, "
             f"{fit['n_drawn']} drawn): status {fit['status']}; z_L = {_fmt(fit['z_l'])} {unit} "
             f"({'recorded' if fit['z_l_source'] == 'given' else 'estimated'})")
    if fit.get("stale"):
        facts += "; STALE: a test changed since this fit, re-run the analysis"
    blocks.append(Para(facts, "facts"))
    if fit["status"] != "ok" and fit.get("message"):
        blocks.append(Para(f"fit message: {fit['message']}", "note"))
    if not s.usable:
        return blocks + [Para("no usable fit: no figures for this scheme", "note")]
    heights = fg.pick_heights(list(s.experimental) or list(s.theoretical))
    png = fg.iez_figure(s.label, s.dip_deg, fit["z_l"], unit,
                        {h: s.experimental[h] for h in heights if h in s.experimental},
                        {h: dense_outline(s.theoretical[h], h, fit, s.dip_deg) for h in heights if h in s.theoretical})
    iez = [Heading(3, "Isolated extraction zone (Fig. 4 of the paper)"),
           Image(f"iez_{_slug(s.label)}.png",
                 f"{s.label}: experimental IEZ boundary (dots, pooled repetitions) and theoretical outline of the fit "
                 "(lines: the stored theoretical points at the marker levels, joined by the same model) for draw "
                 f"heights {', '.join(f'{h:g}' for h in heights)} {unit}; z_L dashed, upper flow axis dash-dotted, "
                 "parallel to the inclined wall.", png, "square")]
    agreement = []
    if s.agreement:
        rows = [[_fmt(a["height_m"] / LENGTH_UNITS_M[unit], 2), str(a["n_levels"]),
                 _fmt(None if a["mean_distance_m"] is None else a["mean_distance_m"] * 1000, 1),
                 _fmt(None if a["max_distance_m"] is None else a["max_distance_m"] * 1000, 1),
                 _fmt(a["overlap"], 3)] for a in s.agreement]
        agreement = [Heading(3, "Experimental against theoretical IEZ"),
                     Table([f"H [{unit}]", "levels", "mean dist. [mm]", "max dist. [mm]", "overlap"], rows,
                           "Per draw height H: distance between the experimental boundary points and the theoretical "
                           "outline on the same levels, and the overlap of the two zones (intersection over union, "
                           "1 = identical; view iez_agreement).")]
    blocks.append(Row([iez, agreement]) if agreement else iez[0])
    if not agreement:
        blocks.append(iez[1])
    if s.residuals is not None and s.residuals["observed"].size:
        r = s.residuals
        blocks.append(Heading(3, "Residuals of the fit"))
        blocks.append(Image(f"residuals_{_slug(s.label)}.png",
                            f"{s.label}: ln of each drawn marker's step midpoint against the fitted ln Q0 "
                            f"(Q0 in {unit}²), and the residuals by level. Only drawn markers are shown: on the top "
                            "levels only the early-drawn ones are, so their residuals lean negative.",
                            fg.residual_figure(s.label, unit, r["level"], r["observed"], r["fitted"], fit["sigma"])))
    if s.repetitions:
        paper = s.paper if unit == PAPER_LENGTH_UNIT else None
        blocks.append(Heading(3, "Repeatability across repetitions"))
        blocks.append(Image(f"repeatability_{_slug(s.label)}.png",
                            f"{s.label}: each repetition fitted alone (dots, 95 % intervals) beside the pooled "
                            "fit (diamond, shaded 95 % interval)" + ("; the paper's value dashed." if paper else "."),
                            fg.repeatability_figure(s.label, unit, s.repetitions, fit, paper)))
    return blocks


def skipped_table(skipped: list[dict], shown: int = 8) -> Table:
    """The latest run's skipped steps, one row per step and reason, with the subjects."""
    groups: dict[tuple[str, str], list[str]] = {}
    for row in skipped:  # a reason that names its subject is grouped with the same reason for others
        reason = (row["reason"] or "").replace(row["subject"], "…") if row["subject"] else row["reason"] or ""
        groups.setdefault((row["step"], reason), []).append(row["subject"])
    rows = [[step, str(len(subjects)), reason,
             ", ".join(subjects[:shown]) + (f" … (+{len(subjects) - shown})" if len(subjects) > shown else "")]
            for (step, reason), subjects in groups.items()]
    return Table(["step", "skipped", "reason", "subjects"], rows,
                 f"Steps that run {skipped[0]['run_id']}, the latest recorded run, skipped.")


def _plain_table(rows: list[dict], columns: list[str], caption: str) -> Table:
    return Table(columns, [[_fmt(r.get(c)) for c in columns] for r in rows], caption)


def document(data: ReportData) -> list:
    """The report as blocks (same content for HTML and Markdown)."""
    schemes = data.schemes
    ok = sum(s.fit["status"] == "ok" for s in schemes)
    blocks: list = [
        Heading(1, "drawlab report: two-zone gravity-flow fits"),
        Para(f"database {data.database} · generated {data.generated_at} · drawlab {__version__}", "facts"),
        Cards([(str(len(data.tests)), "tests stored"), (f"{ok}/{len(schemes)}", "schemes fitted ok"),
               (str(sum(r["times"] for r in data.refused)), "refusals recorded"),
               (str(len(data.skipped)), "steps skipped")]),
    ]
    usable = [s for s in schemes if s.usable]
    if usable:
        converted = [in_unit(s.fit, PAPER_LENGTH_UNIT) for s in usable]
        blocks.append(Image("overview.png", "Pooled estimates of every scheme (95 % intervals) and the paper's "
                            f"Table 1 values; lengths in {PAPER_LENGTH_UNIT}.",
                            fg.overview_figure([s.label for s in usable], converted, [s.paper for s in usable],
                                               PAPER_LENGTH_UNIT)))
    if schemes:
        blocks += table1_blocks(schemes)
    else:
        blocks.append(Para("No fits stored yet: run `drawlab run` first.", "note"))
    for s in schemes:
        blocks += scheme_blocks(s)
    blocks.append(Heading(2, "Refused inputs"))
    if data.refused:
        blocks.append(_plain_table(data.refused, ["test_id", "path", "file", "line", "field", "reason", "times",
                                                  "last_refused_at"],
                                   f"Newest refusals first (up to {LIST_LIMIT}); 'times' counts repeated refusals."))
    else:
        blocks.append(Para("None: every input offered was stored."))
    blocks.append(Heading(2, "Skipped steps"))
    if data.skipped:
        blocks.append(skipped_table(data.skipped))
    else:
        blocks.append(Para("None in the latest recorded run."))
    blocks.append(Heading(2, "Provenance"))
    blocks.append(_plain_table(data.code_versions, ["code_version", "fits", "first_fit", "last_fit"],
                               "Code that made the stored fits (fit_result.code_version) and when (UTC)."))
    if data.runs:
        blocks.append(_plain_table(data.runs, ["run_id", "started_at", "finished_at", "status", "code_version"],
                                   "Latest pipeline runs when this report was made (UTC)."))
    blocks.append(_plain_table(data.tests, ["test_id", "repetition", "n_markers", "n_drawn", "total_mass_kg",
                                            "content_sha256", "ingested_at"],
                               "Inputs: every stored test and the SHA-256 of its files as ingested (UTC times)."))
    if data.grid_files:
        blocks.append(Para("Theoretical grids found: " + ", ".join(p.name for p in data.grid_files), "note"))
    return blocks


# --- rendering ----------------------------------------------------------------------

CSS = """
:root { --ours: #1f5fa8; --ink: #1d2433; --muted: #5d6678; --line: #e3e6ec; --bg: #f6f7f9; }
* { box-sizing: border-box; }
body { margin: 0; background: var(--bg); color: var(--ink);
       font: 15px/1.5 -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; }
main { max-width: 1180px; margin: 0 auto; padding: 28px 24px 60px; }
h1 { font-size: 28px; margin: 0 0 4px; }
h3 { font-size: 15px; margin: 22px 0 4px; color: var(--muted); text-transform: uppercase; letter-spacing: .04em; }
h2 { font-size: 20px; margin: 36px 0 10px; padding-top: 14px; border-top: 3px solid var(--ours); }
p { margin: 8px 0; }
p.facts { color: var(--muted); }
p.note { color: var(--muted); font-size: 13.5px; max-width: 900px; }
.cards { display: flex; gap: 14px; flex-wrap: wrap; margin: 18px 0 8px; }
.card { background: #fff; border: 1px solid var(--line); border-radius: 10px; padding: 12px 18px; min-width: 150px; }
.card b { display: block; font-size: 24px; color: var(--ours); }
.card span { color: var(--muted); font-size: 13px; }
figure { margin: 16px 0; background: #fff; border: 1px solid var(--line); border-radius: 10px; padding: 12px; }
figure.square { max-width: 720px; }
.row figure.square { max-width: none; }
.row { display: grid; grid-template-columns: minmax(0, 1.35fr) minmax(0, 1fr); gap: 18px; align-items: start; }
.row figure, .row .table-wrap { margin-top: 8px; }
.row th { white-space: normal; }
@media (max-width: 900px) { .row { grid-template-columns: 1fr; } }
figure img { display: block; max-width: 100%; height: auto; margin: 0 auto; }
figcaption { color: var(--muted); font-size: 13px; margin-top: 6px; }
.table-wrap { overflow-x: auto; background: #fff; border: 1px solid var(--line); border-radius: 10px; margin: 12px 0; }
table { border-collapse: collapse; width: 100%; font-size: 13.5px; font-variant-numeric: tabular-nums; }
caption { caption-side: bottom; text-align: left; color: var(--muted); font-size: 12.5px; padding: 8px 12px; }
th, td { padding: 6px 10px; border-bottom: 1px solid var(--line); text-align: right; white-space: nowrap; }
th { background: #eef1f6; position: sticky; top: 0; }
th:first-child, td:first-child, td.head { text-align: left; }
td.head { font-weight: 600; }
tbody tr:nth-child(4n+1), tbody tr:nth-child(4n+2) { background: #fafbfd; }
.table1 td:nth-child(2), .table1 th:nth-child(2) { text-align: left; color: var(--muted); }
.table1 tbody tr:nth-child(2n) td { border-bottom: 2px solid #cfd5df; }
td .sub { display: block; color: var(--muted); font-size: 11.5px; }
td.in { color: #1b7a3d; }
td.out { color: #b35c00; font-weight: 600; }
"""


def _html_cell(cell: Cell | str, tag: str = "td") -> str:
    cell = cell if isinstance(cell, Cell) else Cell(cell)
    css = f' class="{cell.css}"' if cell.css else ""
    sub = f'<span class="sub">{html.escape(cell.sub)}</span>' if cell.sub else ""
    return f"<{tag}{css}>{html.escape(cell.text)}{sub}</{tag}>"


def _html_block(b) -> str:
    if isinstance(b, Heading):
        return f"<h{b.level}>{html.escape(b.text)}</h{b.level}>"
    if isinstance(b, Para):
        return f'<p class="{b.kind}">{html.escape(b.text)}</p>'
    if isinstance(b, Cards):
        return '<div class="cards">' + "".join(
            f'<div class="card"><b>{html.escape(n)}</b><span>{html.escape(t)}</span></div>' for n, t in b.items
        ) + "</div>"
    if isinstance(b, Table):
        head = "".join(_html_cell(c, "th") for c in b.columns)
        body = "".join("<tr>" + "".join(_html_cell(c) for c in row) + "</tr>" for row in b.rows)
        caption = f"<caption>{html.escape(b.caption)}</caption>" if b.caption else ""
        css = f' class="{b.css}"' if b.css else ""
        return (f'<div class="table-wrap"><table{css}>{caption}<thead><tr>{head}</tr></thead>'
                f"<tbody>{body}</tbody></table></div>")
    if isinstance(b, Image):
        data = base64.b64encode(b.png).decode("ascii")
        return (f'<figure class="{b.css}"><img src="data:image/png;base64,{data}" alt="{html.escape(b.caption)}">'
                f"<figcaption>{html.escape(b.caption)}</figcaption></figure>")
    if isinstance(b, Row):
        return '<div class="row">' + "".join(
            "<div>" + "\n".join(map(_html_block, column)) + "</div>" for column in b.columns) + "</div>"
    raise TypeError(f"unknown block {b!r}")


def to_html(blocks: list, title: str = "drawlab report", key: str | None = None) -> str:
    """A self-contained HTML page: inline CSS, figures as data URIs, no external references."""
    key_meta = f'<meta name="drawlab-report-key" content="{key}">\n' if key else ""
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n{key_meta}'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{html.escape(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n"
            + "\n".join(map(_html_block, blocks)) + "\n</main>\n</body>\n</html>\n")


def _md_cell(cell: Cell | str) -> str:
    cell = cell if isinstance(cell, Cell) else Cell(cell)
    text = f"**{cell.text}**" if cell.css == "head" and cell.text else cell.text
    text = f"{text} {cell.sub}" if cell.sub else text
    return text.replace("|", "\\|").replace("\n", " ")


def _md_block(b, figures_dir: str) -> str:
    if isinstance(b, Heading):
        return "#" * b.level + " " + b.text
    if isinstance(b, Para):
        return f"*{b.text}*" if b.kind == "note" else b.text
    if isinstance(b, Cards):
        return " · ".join(f"**{n}** {t}" for n, t in b.items)
    if isinstance(b, Table):
        lines = ["| " + " | ".join(_md_cell(c) for c in b.columns) + " |",
                 "|" + "|".join("---" for _ in b.columns) + "|"]
        lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
        return "\n".join(lines) + (f"\n\n*{b.caption}*" if b.caption else "")
    if isinstance(b, Image):
        return f"![{b.name.removesuffix('.png')}]({figures_dir}/{b.name})\n\n*{b.caption}*"
    if isinstance(b, Row):
        return "\n\n".join(_md_block(x, figures_dir) for column in b.columns for x in column)
    raise TypeError(f"unknown block {b!r}")


def to_markdown(blocks: list, figures_dir: str = "figures") -> str:
    """The same blocks as Markdown; figures referenced as ``figures_dir/NAME``."""
    return "\n\n".join(_md_block(b, figures_dir) for b in blocks) + "\n"


def _images(blocks: list):
    for b in blocks:
        if isinstance(b, Image):
            yield b
        elif isinstance(b, Row):
            for column in b.columns:
                yield from _images(column)


def report_code_version() -> str:
    """drawlab's version plus a digest of the code that draws and renders the report."""
    import hashlib

    import matplotlib

    digest = hashlib.sha256(matplotlib.__version__.encode())
    for module in (Path(__file__), Path(fg.__file__)):
        digest.update(module.read_bytes())
    return f"{__version__}+{digest.hexdigest()[:12]}"


def report_key(data: ReportData) -> str:
    """SHA-256 of everything the report shows that a rerun can change, but not of times that
    change on every run (generation time, run list, how often a refusal repeated)."""
    import hashlib
    import json

    content = dict(
        code=report_code_version(), database=data.database,
        schemes=[dict(fit=s.fit, repetitions=s.repetitions, agreement=s.agreement) for s in data.schemes],
        tests=data.tests, code_versions=data.code_versions, grids=[p.name for p in data.grid_files],
        refused=sorted({json.dumps([r[k] for k in ("test_id", "path", "file", "line", "field", "reason")], default=str)
                        for r in data.refused}),
        skipped=sorted((r["step"], r["subject"], r["reason"] or "") for r in data.skipped),
    )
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


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (never half a file)."""
    import os

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_report(data: ReportData, out_dir: Path) -> tuple[Path, Path]:
    """Render ``data`` into ``out_dir``: figures first, then report.md, then report.html (with its key)."""
    out_dir = Path(out_dir)
    blocks = document(data)
    figures_dir = out_dir / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    images = list(_images(blocks))
    names = {b.name for b in images}
    for stale in figures_dir.glob("*.png"):  # figures of an earlier report that this one has not
        if stale.name not in names:
            stale.unlink()
    for b in images:
        _write_atomic(figures_dir / b.name, b.png)
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    _write_atomic(md_path, to_markdown(blocks).encode("utf-8"))
    _write_atomic(html_path, to_html(blocks, key=report_key(data)).encode("utf-8"))
    return html_path, md_path


def build_report(url: str, out_dir: Path, grids_dir: Path | None = None) -> tuple[Path, Path]:
    """Write ``out_dir/report.html`` (self-contained) and ``out_dir/report.md`` (+ ``figures/*.png``)."""
    return write_report(load_report_data(url, grids_dir), Path(out_dir))


def write_report_if_changed(url: str, out: Path, force: bool = False) -> tuple[str, str]:
    """The pipeline's report step: ``out/report/`` from the database (grids listed from ``out/grids``).

    Returns ("ran", what was written) or ("skipped", why): an existing report made from the
    same results, inputs and report code (``report_key``) is left alone.
    """
    out_dir = Path(out) / "report"
    data = load_report_data(url, Path(out) / "grids")
    unchanged = stored_report_key(out_dir / "report.html") == report_key(data) and (out_dir / "report.md").exists()
    if unchanged and not force:
        return "skipped", "results, inputs and report code unchanged"
    html_path, md_path = write_report(data, out_dir)
    n_figures = len(list((out_dir / "figures").glob("*.png")))
    return "ran", f"wrote {html_path} and {md_path} ({n_figures} figures)"


def report_command(out: Path, db: str | None) -> int:
    """CLI entry: the report into ``out/report/`` (grids listed from ``out/grids/``); exit code."""
    from sqlalchemy.exc import SQLAlchemyError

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
