"""The report's content as plain objects for the templates: tables of text cells and PNG figures.

``build_document(data)`` turns a ``ReportData`` into a ``Document``; the Jinja2 templates
(``templates/report.html.j2``, ``report.md.j2``) lay the same document out twice.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from dataclasses import dataclass, field

import numpy as np

from pipeline import __version__
from pipeline.analysis.outlines import dense_outline, preferred_outlines
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.publish.report.data import (
    LIST_LIMIT,
    PAPER_LENGTH_UNIT,
    SUSPECT_COLUMNS,
    WARNING_COLUMNS,
    ReportData,
    SchemeReport,
    in_unit,
)
from pipeline.publish.report.figurecache import fg  # pipeline.publish.figures, each figure drawn once per content
from pipeline.store.runlog import LAST_RUN_FILE


@dataclass
class Cell:
    text: str
    sub: str = ""  # secondary text (an interval), shown smaller
    css: str = ""  # in | out | head | status | wrap
    span: int = 1  # columns this cell covers


@dataclass
class Table:
    columns: list[str]
    rows: list[list[Cell]]
    caption: str = ""
    css: str = ""


@dataclass
class Image:
    name: str  # file name in figures/
    caption: str
    png: bytes  # or a figurecache.PendingFigure until the figure cache's block ends (render.write_report)
    css: str = "wide"  # wide | square


@dataclass
class Section:
    """A list section: a table, or one sentence when there is nothing to list."""

    title: str
    table: Table | None
    empty: str
    note: str = ""


@dataclass
class SchemeSection:
    title: str
    facts: str
    notes: list[str]
    iez: Image | None = None
    agreement: Table | None = None
    residuals: Image | None = None
    repeatability: Image | None = None
    flow_law: str = ""  # which law the markers support, in one sentence
    laws: Table | None = None
    design: Table | None = None  # predicted precision per layout (drawlab design)


@dataclass
class Document:
    title: str
    facts: str
    cards: list[tuple[str, str]]
    overview: Image | None
    table1: Table | None
    table1_note: str
    schemes: list[SchemeSection]
    lists: list[Section]
    provenance: list[Table]
    grid_files: list[str] = field(default_factory=list)
    forecasts: list["ForecastSection"] = field(default_factory=list)
    stopes: list[Section] = field(default_factory=list)

    def images(self) -> list[Image]:
        found = [self.overview] + [i for s in self.schemes for i in (s.iez, s.residuals, s.repeatability)]
        found += [f.image for f in self.forecasts]
        return [i for i in found if i is not None]


def fmt(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    if isinstance(value, dt.datetime):
        return value.isoformat(sep=" ", timespec="seconds")
    if isinstance(value, dt.date):
        return value.isoformat()
    return str(value)


def significant(value, figures: int = 4) -> str:
    """A number to ``figures`` significant figures (never 0.000 for a small one)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{float(value):#.{figures}g}".rstrip(".")  # trailing zeros kept: 1.420, not 1.42


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


TABLE1_PARAMETERS = ("z_l", "alpha", "beta", "r_a", "alpha1", "beta1", "f", "r_b", "sigma")


def _table1_header(unit: str) -> list[str]:
    names = {"r_a": "r_A", "r_b": "r_B"}
    return ["scheme", "source"] + [
        fg.SYMBOLS.get(n, names.get(n, n)) + (f" [{fg.parameter_unit(n, unit)}]" if fg.parameter_unit(n, unit) else "")
        for n in TABLE1_PARAMETERS]


def _our_cells(s: SchemeReport, unit: str) -> list[Cell]:
    if not s.ok:  # never numbers that look like a good fit
        message = f": {s.fit['message']}" if s.fit.get("message") else ""
        return [Cell(f"status {s.fit['status']}{message}", css="status", span=len(TABLE1_PARAMETERS))]
    ours, cells = in_unit(s.fit, unit), []
    for name in TABLE1_PARAMETERS:
        low, high = ("_low", "_high") if name == "z_l" else ("_ci_low", "_ci_high")
        lo, hi = ours.get(name + low), ours.get(name + high)
        sub = f"[{significant(lo)}, {significant(hi)}]" if lo is not None and hi is not None else ""
        if name == "z_l":
            sub = sub or ("recorded" if ours.get("z_l_source") == "given" else "")
        cells.append(Cell(significant(ours.get(name)), sub))
    return cells


def _paper_cells(s: SchemeReport, unit: str) -> list[Cell]:
    ours, cells = in_unit(s.fit, unit), []
    for name in TABLE1_PARAMETERS:
        value = (s.paper or {}).get(name)
        lo, hi = ours.get(f"{name}_ci_low"), ours.get(f"{name}_ci_high")
        if value is None:
            cells.append(Cell("–"))
        elif s.ok and lo is not None and hi is not None:
            inside = lo <= value <= hi
            cells.append(Cell(f"{fmt(value)} {'✓' if inside else '✗'}", css="in" if inside else "out"))
        else:
            cells.append(Cell(fmt(value)))
    return cells


def table1(schemes: list[SchemeReport]) -> tuple[Table, str]:
    unit = PAPER_LENGTH_UNIT
    rows = []
    for s in schemes:
        rows.append([Cell(f"{s.dip_deg:g}° / {s.ore_width_m * 100:g} cm", css="head"),
                     Cell(f"drawlab ({s.fit['method']}, pooled)"), *_our_cells(s, unit)])
        rows.append([Cell("", css="head"), Cell("paper, Table 1"), *_paper_cells(s, unit)])
    units = sorted({s.unit for s in schemes})
    note = (f"Lengths: our fits are in {', '.join(units) or '–'} (the length unit of each fit); the table states "
            f"every length-bearing parameter in {unit}. The paper gives no unit for its parameters: its values "
            f"are read in {unit}, the reading the sample data assume (sample_data/README.md, docs/theory.md). "
            "f, α, α₁ and r are pure numbers. z_L: the paper gives none; ours is the mean of the tests' recorded "
            "z_demarcation ('recorded') or estimated from the markers (with its 95 % profile interval). "
            "σ: scatter of ln discharge. A fit whose status is not ok shows its status and message instead "
            "of numbers.")
    caption = ("Our value with its 95 % interval in brackets; the paper's value below it, ✓ when it lies inside "
               "our 95 % interval, ✗ when not.")
    return Table(_table1_header(unit), rows, caption, "table1"), note


def agreement_table(rows: list[dict], unit: str) -> Table:
    """Experimental against theoretical IEZ per draw height, every length in ``unit``."""
    per_m = 1.0 / LENGTH_UNITS_M[unit]

    def length(value):
        return fmt(None if value is None else value * per_m, 3)

    body = [[Cell(length(a["height_m"])), Cell(str(a["n_levels"])), Cell(length(a["mean_distance_m"])),
             Cell(length(a["max_distance_m"])), Cell(fmt(a["overlap"], 3))] for a in rows]
    return Table([f"H [{unit}]", "levels", f"mean dist. [{unit}]", f"max dist. [{unit}]", "overlap [–]"], body,
                 f"Lengths in {unit}. Per draw height H: distance between the experimental boundary points and "
                 "the theoretical outline on the same levels, and the overlap of the two zones (intersection over "
                 "union, 1 = identical; view iez_agreement).")


def law_sentence(rows: list[dict]) -> str:
    """The model_comparison rows of one scheme in one sentence (``pipeline.analysis.comparison.preference_sentence``)."""
    from pipeline.analysis.comparison import LawFit, preference_sentence

    def num(value):
        return math.nan if value is None else float(value)

    fits = [LawFit(model=r["model"], status=r["status"], message=r["message"] or "",
                   n_parameters=int(r["n_parameters"] or 0), loglik=num(r["loglik"]), aic=num(r["aic"]),
                   bic=num(r["bic"]), akaike_weight=num(r["akaike_weight"]) if r["akaike_weight"] is not None else 0.0,
                   preferred=bool(r["preferred"]), indistinct_from=r.get("indistinct_from")) for r in rows]
    return "Flow law: " + preference_sentence(fits) + "."


def validation_sentence(rows: list[dict]) -> str:
    """The held-out check (view scheme_validation) in one sentence per model."""
    parts = []
    for r in rows:
        if r["status"] == "failed" or r["heldout_coverage_90"] is None:
            parts.append(f"{r['model']}: no held-out check ({r['message']})")
            continue
        parts.append(f"{r['model']}: the 90 % predictive interval covers {100 * r['heldout_coverage_90']:.1f} % of "
                     f"the {r['n_markers']} markers of left-out repetitions ({r['n_folds']} folds), log score "
                     f"{fmt(r['heldout_log_score'], 3)} per marker, KS p = {fmt(r['ks_p_value'], 3)}"
                     + (f" ({r['status']}: {r['message']})" if r["status"] != "ok" else ""))
    return "Held-out check (leave one repetition out): " + "; ".join(parts) + "."


def law_table(rows: list[dict]) -> Table:
    """Every flow law fitted to the scheme with the same likelihood (view model_comparison)."""
    body = [[Cell(("★ " if r["preferred"] else "≈ " if r.get("indistinct_from") else "") + r["model"]),
             Cell(str(r["n_parameters"])),
             Cell(fmt(r["loglik"], 1)), Cell(fmt(r["aic"], 1)), Cell(fmt(r["bic"], 1)),
             Cell(fmt(r["delta_aic"], 1)), Cell(fmt(r["akaike_weight"], 3)),
             Cell(f"{fmt(r['lrt_p_value'], 3)} vs {r['lrt_against']}" if r["lrt_against"] else "–"),
             Cell(r["status"] if r["status"] != "failed" else f"failed: {r['message']}")] for r in rows]
    return Table(["law", "k", "ln L", "AIC", "BIC", "ΔAIC", "Akaike weight", "LRT p", "status"], body,
                 "Every flow law fitted to the pooled markers with the default fit's likelihood, ranked by BIC; "
                 "★ the preferred law (smallest BIC, its maximum sound); ≈ the two laws the data do not tell apart "
                 "(AIC and BIC disagree, or their BICs lie within 6), when no law is preferred; LRT p: "
                 "likelihood-ratio test against the larger nested law (for one_zone against two_zone only with "
                 "z_L estimated, and approximate, docs/laws.md); status: the checks every fit passes "
                 "(docs/theory.md).")


def design_table(rows: list[dict]) -> Table:
    """Predicted relative SEs per layout (view design_prediction), as tested first."""
    layouts = sorted({r["layout"] for r in rows}, key=lambda name: (name != "as_tested", name.startswith("greedy:"), name))
    names = [n for n in ("alpha", "beta", "alpha1", "beta1", "f", "sigma", "p_misread", "p_lost")
             if any(r["parameter"] == n for r in rows)]
    cell = {(r["layout"], r["parameter"]): r for r in rows}

    def pct(r):
        return "–" if r is None or r["predicted_rel_se"] is None else f"{100 * r['predicted_rel_se']:.1f} %"

    body = []
    for layout in layouts:
        first = next(r for r in rows if r["layout"] == layout)
        body.append([Cell(layout), Cell(str(first["n_markers"])), Cell(str(first["repetitions"])),
                     Cell(fmt(first["step_mass"], 2)), *(Cell(pct(cell.get((layout, n)))) for n in names)])
    return Table(["layout", "markers a test", "repetitions", "step mass [kg]", *names], body,
                 "Predicted relative standard errors of the default fit from the expected information of its "
                 "likelihood at the fitted parameters (drawlab design, docs/design.md); as_tested: the stored "
                 "tests' own markers, steps and repetitions; greedy: the positions chosen for it.")


def scheme_section(s: SchemeReport) -> SchemeSection:
    fit, unit = s.fit, s.unit
    facts = (f"fit {fit['method']} (pooled over {fit['n_tests']} tests, {fit['n_markers']} markers, "
             f"{fit['n_drawn']} drawn): status {fit['status']}; z_L = {fmt(fit['z_l'])} {unit} "
             f"({'recorded' if fit['z_l_source'] == 'given' else 'estimated'})")
    notes = []
    if fit.get("stale"):
        notes.append("STALE: a test changed since this fit, re-run the analysis.")
    if not s.ok and fit.get("message"):
        notes.append(f"fit message: {fit['message']}")
    section = SchemeSection(f"{s.label}: dip {s.dip_deg:g}°, ore width {s.ore_width_m * 100:g} cm", facts, notes)
    if s.laws:
        section.flow_law, section.laws = law_sentence(s.laws), law_table(s.laws)
    if s.validation:
        section.flow_law = (section.flow_law + " " if section.flow_law else "") + validation_sentence(s.validation)
    if s.design:
        section.design = design_table(s.design)
    if s.misfit_markers:
        notes.append(f"{s.misfit_markers} suspect markers lie in a cluster that the check residuals flagged: the "
                     "two-zone model does not follow the flow there, so they are listed as misfit, not as record "
                     "errors (docs/theory.md).")
    if not s.usable:
        notes.append("No usable fit: no figures for this scheme.")
        return section
    heights = fg.pick_heights(list(s.experimental) or list(s.theoretical))
    ore_width = s.ore_width_m / LENGTH_UNITS_M[unit]
    other = preferred_outlines(s.preferred_law, heights, unit) if s.preferred_law else None
    alternative = (s.preferred_law["model"], other) if other else None
    walls = tuple(None if w is None else w / LENGTH_UNITS_M[unit] for w in s.walls_m)
    known = any(w is not None for w in walls)
    png = fg.iez_figure(s.label, s.dip_deg, fit["z_l"], unit,
                        {h: s.experimental[h] for h in heights if h in s.experimental},
                        {h: dense_outline(s.theoretical[h], h, fit, s.dip_deg) for h in heights if h in s.theoretical},
                        ore_width=ore_width, alternative=alternative, walls=walls if known else None)
    section.iez = Image(
        f"iez_{_slug(s.label)}.png",
        f"{s.label}: experimental IEZ boundary (dots, pooled repetitions) and theoretical outline of the fit "
        "(lines: the stored theoretical points at the marker levels, joined by the same model) for draw heights "
        f"{', '.join(f'{h:g}' for h in heights)} {unit}; z_L dashed, lower flow axis dotted, upper flow axis "
        f"dash-dotted; grey: the ore body's walls at dip {s.dip_deg:g}°, {ore_width:g} {unit} apart horizontally "
        + (" (where the tests record them: footwall_x0, hanging_wall_x0)" if known else
           " (the tests do not say where the walls are: drawn by a convention, centred on the upper flow axis; "
           "give footwall_x0 and hanging_wall_x0 in test.toml, docs/format.md)")
        + (f"; dashed: the outline of {alternative[0]}, the flow law the markers prefer or cannot tell from "
           "two_zone (model_comparison)."
           if alternative else "."), png, "square")
    if s.agreement:
        section.agreement = agreement_table(s.agreement, unit)
    if s.residuals is not None and "residual" in s.residuals and s.residuals["residual"].size:
        r = s.residuals
        section.residuals = Image(
            f"residuals_{_slug(s.label)}.png",
            f"{s.label}: randomized quantile residuals of the pooled fit, Φ⁻¹ of each marker's randomized PIT under "
            "its predictive distribution (drawn and undrawn markers alike; view marker_residual), by level and "
            "against N(0, 1), with the held-out ones (each marker predicted by the fit that left its repetition "
            "out). When the model is right they are a sample of N(0, 1).",
            fg.residual_figure(s.label, unit, r["level"], r["residual"], r["drawn"], r["heldout"]))
    elif s.residuals is not None and s.residuals["observed"].size and fit.get("sigma"):  # before schema 0005
        r = s.residuals
        section.residuals = Image(
            f"residuals_{_slug(s.label)}.png",
            f"{s.label}: residuals ln(step midpoint) − fitted ln Q0 of the drawn markers (Q0 in {unit}²), in units "
            "of the fit's σ: a database analysed before the quantile residuals (re-run the analysis).",
            fg.residual_figure(s.label, unit, r["level"], (r["observed"] - r["fitted"]) / fit["sigma"],
                               np.ones(r["level"].size, bool)))
    if s.repetitions:
        paper = s.paper if unit == PAPER_LENGTH_UNIT else None
        section.repeatability = Image(
            f"repeatability_{_slug(s.label)}.png",
            f"{s.label}: each repetition fitted alone (dots, 95 % intervals) beside the pooled fit (diamond, shaded "
            "95 % interval)" + ("; the paper's value dashed" if paper else "") + "; an estimate far beyond "
            "the others is a triangle at the axis's edge with its value.",
            fg.repeatability_figure(s.label, unit, s.repetitions, fit, paper))
    return section


WRAPPED = {"path", "reason", "message", "content_sha256", "code_version", "file", "source"}


def plain_table(rows: list[dict], columns: tuple[str, ...] | list[str], caption: str) -> Table:
    """One column per name; long free text and hashes wrap instead of widening the table."""
    return Table(list(columns), [[Cell(fmt(r.get(c)), css="wrap" if c in WRAPPED else "") for c in columns]
                                 for r in rows], caption)


def _shown(data: ReportData, view: str) -> str:
    total = data.counts.get(view, 0)
    return f"{total} in all, the first {LIST_LIMIT} shown" if total > LIST_LIMIT else f"{total} in all"


def _superseded_note(data: ReportData) -> str:
    n = data.counts.get("refused_superseded", 0)
    if not n:
        return ""
    return (f" {n} earlier refusal{'s were' if n > 1 else ' was'} superseded by a later ingest of the same folder "
            "or test (kept in table refused_input, with superseded_at).")


def _list_sections(data: ReportData) -> list[Section]:
    sections = [
        Section("Refused inputs",
                plain_table(data.refused, ["test_id", "path", "file", "line", "field", "reason", "times",
                                           "last_refused_at"],
                            f"Refusals no later ingest of the same folder superseded, newest first (up to "
                            f"{LIST_LIMIT}); 'times' counts repeated refusals.{_superseded_note(data)}")
                if data.refused else None,
                ("None current." if data.counts.get("refused_superseded") else
                 "None: every input offered was stored.") + _superseded_note(data)),
    ]
    if data.warnings is not None:
        sections.append(Section(
            "Ingest warnings",
            plain_table(data.warnings, WARNING_COLUMNS,
                        f"Warnings on stored tests with implausible values (view test_warning; "
                        f"{_shown(data, 'test_warning')}); the tests were stored.")
            if data.warnings else None,
            "No test raised a warning."))
    if data.suspects is not None:
        sections.append(Section(
            "Suspect markers",
            plain_table(data.suspects, SUSPECT_COLUMNS,
                        "Markers whose record the default fit finds unlikely (view suspect_marker; "
                        f"{_shown(data, 'suspect_marker')}): misread = drawn in a step the fit does not expect, "
                        "lost = recorded as undrawn although the fit expects it drawn; expected steps: where the fit "
                        "expects the marker (empty high: beyond the last step); probability: the fit's posterior "
                        "probability of that kind.")
            if data.suspects else None,
            "No marker looks misread or lost."))
    # run-specific facts live in last_run.txt, so an unchanged run leaves this page as it is
    sections.append(Section("Latest run", None, f"The latest run's steps, the skipped ones with their reasons: "
                            f"{LAST_RUN_FILE} next to this report (drawlab run writes it on every run)."))
    return sections


def _provenance(data: ReportData) -> list[Table]:
    tables = [plain_table(data.code_versions, ["code_version", "fits", "first_fit", "last_fit"],
                          "Code that made the stored fits (fit_result.code_version) and when (UTC).")]
    tables.append(plain_table(data.tests, ["test_id", "repetition", "source", "n_markers", "n_drawn",
                                           "total_mass_kg", "content_sha256", "ingested_at_utc"],
                              "Inputs: every stored test, its source (from its operator and notes: a lab test, a "
                              "simulation from drawlab's flow law by drawlab simulate, or the DEM twin by drawlab "
                              "simulate --engine dem on LAMMPS, docs/dem.md) and the SHA-256 of its files as "
                              "ingested (UTC times)."))
    return tables


def build_document(data: ReportData) -> Document:
    """The report's content (the same for HTML and Markdown)."""
    schemes = data.schemes
    ok = [s for s in schemes if s.ok]
    overview = None
    if ok:
        converted = [in_unit(s.fit, PAPER_LENGTH_UNIT) for s in ok]
        overview = Image("overview.png", "Pooled estimates of every scheme whose fit is ok (95 % intervals) and the "
                         f"paper's Table 1 values; lengths in {PAPER_LENGTH_UNIT}.",
                         fg.overview_figure([s.label for s in ok], converted, [s.paper for s in ok],
                                            PAPER_LENGTH_UNIT))
    table, note = table1(schemes) if schemes else (None, "")
    cards = [(str(len(data.tests)), "tests stored"), (f"{len(ok)}/{len(schemes)}", "schemes fitted ok"),
             (str(len(data.refused)), "refusals current")]
    if data.warnings is not None:
        cards.append((str(data.counts.get("test_warning", len(data.warnings))), "ingest warnings"))
    return Document(
        title="drawlab report: two-zone gravity-flow fits",
        facts=f"database {data.database} · generated {data.generated_at} · drawlab {__version__}",
        cards=cards, overview=overview, table1=table, table1_note=note,
        schemes=[scheme_section(s) for s in schemes], lists=_list_sections(data), provenance=_provenance(data),
        grid_files=[p.name for p in data.grid_files], forecasts=forecast_sections(data.forecasts or []),
        stopes=stope_sections(data.stopes or []),
    )


# --- recovery and dilution forecasts (docs/forecast.md) -----------------------------------


@dataclass
class ForecastSection:
    """The schemes' forecasts on one geometry name: a figure, a table and what they say."""

    title: str
    note: str
    image: Image
    table: Table


def recovery_at(curve: dict, drawn: float) -> float:
    """R at a drawn quantity, linear between the curve's points (0 before the first)."""
    q, r = curve["drawn"], curve["recovery"]
    return float(np.interp(drawn, np.concatenate([[0.0], q]), np.concatenate([[0.0], r])))


def forecast_sections(rows: list[dict]) -> list[ForecastSection]:
    sections = []
    for geometry in sorted({r["geometry"] for r in rows}):
        mine = [r for r in rows if r["geometry"] == geometry and r["curve"]["drawn"].size]
        if not mine:
            continue
        # mass is proportional to Q (the tests' density and thickness): exact before the first point too
        kg = [r["dilution_entry_drawn"] * r["curve"]["drawn_mass_kg"][-1] / r["curve"]["drawn"][-1] for r in mine]
        before = [recovery_at(r["curve"], r["dilution_entry_drawn"]) for r in mine]
        body = [[Cell(r["scheme"]), Cell(r["status"], css="status"), Cell(fmt(r["dilution_entry_drawn"])),
                 Cell(fmt(k)), Cell(fmt(b)), Cell(fmt(r["stop_drawn"])), Cell(fmt(r["recovery_at_stop"])),
                 Cell(fmt(r["dilution_at_stop"])), Cell(r["length_unit"]),
                 Cell("; ".join(filter(None, (r.get("warnings"), r["message"]))), css="wrap")]
                for r, k, b in zip(mine, kg, before)]
        table = Table(["scheme", "status", "dilution entry Q", "entry [kg]", "R at entry", "stop Q", "R at stop",
                       "D at stop", "unit", "message"], body,
                      "View forecast_summary; Q in the fit unit squared per unit thickness; R at entry: the ore "
                      "drawn before the first waste arrives; stop: the waste fraction at the drawpoint reaches the "
                      "cutoff.")
        same = len({r["geometry_sha256"] for r in mine}) == 1
        where = ("one ore body for all schemes shown" if same else
                 "not one ore body: each scheme's own " + ("default band (its dip and width, docs/forecast.md)"
                                                           if geometry == "default" else "file of that name"))
        i_min = int(np.argmin(before))
        note = (f"Geometry {geometry}: {where}. Before dilution entry, {mine[i_min]['scheme']} recovers the least "
                f"ore (R = {fmt(before[i_min])})" + (
                    f" and {mine[int(np.argmax(before))]['scheme']} the most (R = {fmt(max(before))})."
                    if len(mine) > 1 else ".")
                + " The model's IEZ holds less than the drawn quantity once it reaches zone B (lower right); "
                  "R and D are areas of starting positions (docs/forecast.md).")
        image = Image(f"forecast_{_slug(geometry)}.png", f"Recovery and dilution forecasts on geometry {geometry}: "
                      "every scheme's default fit, bands from parameter samples.",
                      fg.forecast_figure(f"Recovery and dilution on geometry {geometry}",
                                         [(r["scheme"], r["curve"], k) for r, k in zip(mine, kg)]))
        sections.append(ForecastSection(f"Recovery and dilution forecast: geometry {geometry}", note, image, table))
    return sections


# --- stope designs (docs/stope.md) ------------------------------------------------------------


def stope_sections(rows: list[dict]) -> list[Section]:
    """One section per stored stope: its sublevels (view stope_level) and what the summary says."""
    sections = []
    for r in rows:
        body = [[Cell(str(lv["sublevel"])), Cell(fmt(lv["drift_offset"])),
                 Cell(fmt(lv["drawn"]) + ("" if lv["reached_cutoff"] else " (cap)")), Cell(fmt(lv["recovery"])),
                 Cell(fmt(lv["dilution"])),
                 Cell(fmt(lv["recovery_cum"]), sub="" if lv["recovery_cum_p05"] is None else
                      f"{fmt(lv['recovery_cum_p05'])}–{fmt(lv['recovery_cum_p95'])}"),
                 Cell(fmt(lv["dilution_cum"])), Cell(fmt(lv["ore_left"])), Cell(fmt(lv["ore_left_footwall"]))]
                for lv in r["levels"]]
        u = r["length_unit"]
        table = Table(["sublevel", f"offset [{u}]", f"drawn Q [{u}²]", "R (slice)", "D", "R so far", "D so far",
                       f"ore left [{u}²]", "of which footwall side"], body,
                      "View stope_level; R (slice): ore drawn over the sublevel's own slice (above 1: it recovers "
                      "ore left above); R so far with its 5–95 % band; areas per unit thickness.")
        note = (f"Scheme {r['scheme']}, layout {r['layout']} ({u}, scale 1:{fmt(r['scale'])}"
                + (", the search's best" if r["searched"] else "") + f"): {r['sublevels']} sublevels, "
                f"H = {fmt(r['sublevel_interval'])} {u}, cut-off {fmt(r['cutoff'])}; recovery {fmt(r['recovery'])}, "
                f"dilution {fmt(r['dilution'])}; status {r['status']}"
                + (f": {r['message']}" if r["message"] else "") + ". An isolated-draw law applied sublevel by "
                "sublevel, one drift per sublevel (docs/stope.md).")
        sections.append(Section(f"Stope design: {r['scheme']} on layout {r['layout']}", table, "", note))
    return sections
