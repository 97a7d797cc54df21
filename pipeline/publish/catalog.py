"""What is stored: the tests and schemes, with counts and status (``drawlab tests`` / ``schemes``).

Pure data functions over a session: each returns ``Section`` objects (a title, column
names and rows) and never writes or commits; ``pipeline.publish.tables.render_sections`` renders them. Reads go
through the SQL views (docs/views.md) and name schemes by their ``scheme`` label, never by
float dip and width. Masses are rounded to the decimals of the test's recorded step
masses (as ``drawlab export`` does). Units: lengths in m unless a column names
``length_unit``, masses in kg, times UTC.
"""

from __future__ import annotations

import datetime as dt
import difflib
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy import inspect, text
from sqlalchemy.orm import Session

#: The fitted quantities a scheme's detail lists, with the unit of each ("L" = length_unit).
PARAMETERS = (("alpha", "1"), ("beta", "L^(2-alpha)"), ("alpha1", "1"), ("beta1", "L^(2-alpha1)"), ("f", "1"),
              ("sigma", "1"), ("p_misread", "1"), ("p_lost", "1"))
TEST_COLUMNS = ("test_id", "scheme", "repetition", "n_markers", "n_drawn", "n_steps", "total_mass_kg", "stale")
FIT_COLUMNS = ("method", "status", "z_l", "z_l_source", "length_unit", "alpha", "beta", "alpha1", "beta1", "f",
               "sigma", "r_a", "r_b")
NOT_ANALYSED = "not analysed"
MASS_DECIMALS_MAX = 9  # recorded masses are never given finer than this (kg)


class CatalogError(LookupError):
    """An unknown test or scheme, or a database without drawlab's current views: one line for the user."""


@dataclass(frozen=True)
class Section:
    """Rows to show under a title; ``record``: a single row best shown as field/value pairs."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple, ...]
    record: bool = False

    def as_dicts(self) -> list[dict]:
        return [dict(zip(self.columns, row)) for row in self.rows]


def _rows(session: Session, sql: str, **params) -> list[dict]:
    return [dict(r) for r in session.execute(text(sql), params).mappings()]


def _views(session: Session) -> set[str]:
    return set(inspect(session.connection()).get_view_names())


def _columns(session: Session, view: str) -> list[str]:
    return [c["name"] for c in inspect(session.connection()).get_columns(view)]


def _require_labels(session: Session) -> None:
    views = _views(session)
    if "test_summary" not in views or "scheme" not in _columns(session, "test_summary"):
        raise CatalogError("the database has no drawlab views with scheme labels (schema older than 0003, "
                           "or not a drawlab database): run `drawlab init` to bring it up to date")


def utc_text(value) -> str | None:
    """A stored time as ``YYYY-MM-DD HH:MM:SSZ`` (SQLite gives text, PostgreSQL aware datetimes)."""
    if value is None:
        return None
    if isinstance(value, str):
        value = dt.datetime.fromisoformat(value)
    if value.tzinfo is not None:
        value = value.astimezone(dt.UTC)
    return f"{value:%Y-%m-%d %H:%M:%S}Z"


def recorded_decimals(values: np.ndarray, most: int = MASS_DECIMALS_MAX) -> int:
    """The fewest decimals that write every value as recorded (``most`` at the most).

    A value counts as written with d decimals when rounding it to d decimals changes it by
    no more than float noise (relative 1e-12), e.g. a mass converted from grams.
    """
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    for decimals in range(most + 1):
        if np.allclose(np.round(values, decimals), values, rtol=1e-12, atol=0.0):
            return decimals
    return most


def _mass_decimals(session: Session, test_id: str | None = None) -> dict[str, int]:
    sql = "SELECT t.test_id AS test_id, d.mass_kg AS mass_kg FROM draw_step d JOIN test t ON t.id = d.test_pk"
    rows = _rows(session, sql + (" WHERE t.test_id = :test_id" if test_id else ""), test_id=test_id)
    masses: dict[str, list[float]] = {}
    for row in rows:
        masses.setdefault(row["test_id"], []).append(row["mass_kg"])
    return {t: recorded_decimals(m) for t, m in masses.items()}


def _close_matches(name: str, known: Sequence[str], n: int = 5, cutoff: float = 0.5) -> str:
    """The known names most like ``name`` (case aside), best first, ties in name order."""
    def score(k: str) -> float:
        return difflib.SequenceMatcher(None, name.lower(), k.lower()).ratio()

    close = sorted((k for k in known if score(k) >= cutoff), key=lambda k: (-score(k), k))[:n]
    return f"close matches: {', '.join(close)}" if close else f"none of the {len(known)} stored is close"


# --- the lists ------------------------------------------------------------------------

def list_tests(session: Session, scheme: str | None = None) -> Section:
    """One row per stored test (of ``scheme`` if given): counts, total mass [kg], stale, warnings."""
    _require_labels(session)
    columns = list(TEST_COLUMNS) + (["n_warnings"] if "n_warnings" in _columns(session, "test_summary") else [])
    where = " WHERE scheme = :scheme" if scheme else ""
    rows = _rows(session, f"SELECT {', '.join(columns)} FROM test_summary{where} "
                          "ORDER BY dip_deg DESC, ore_width_m DESC, repetition, test_id", scheme=scheme)
    decimals = _mass_decimals(session)
    for row in rows:
        row["total_mass_kg"] = round(row["total_mass_kg"], decimals.get(row["test_id"], 9))
        row["stale"] = bool(row["stale"])
    return Section("tests", tuple(columns), tuple(tuple(r[c] for c in columns) for r in rows))


_SCHEMES_SQL = """
SELECT s.label AS scheme, s.dip_deg AS dip_deg, s.ore_width_m AS ore_width_m,
    (SELECT COUNT(*) FROM test t WHERE t.scheme_id = s.id) AS n_tests,
    f.method AS method, f.status AS status, f.z_l AS z_l, f.z_l_source AS z_l_source,
    f.length_unit AS length_unit, f.stale AS stale,
    (SELECT MAX(fr.created_at) FROM fit_result fr WHERE fr.scheme_id = s.id) AS last_analysed_utc
FROM scheme s
LEFT JOIN scheme_fit f ON f.scheme = s.label
"""
SCHEME_COLUMNS = ("scheme", "dip_deg", "ore_width_m", "n_tests", "method", "status", "z_l", "z_l_source",
                  "length_unit", "stale", "last_analysed_utc")


def _scheme_rows(session: Session, label: str | None = None) -> list[dict]:
    _require_labels(session)
    where = " WHERE s.label = :label" if label else ""
    rows = _rows(session, _SCHEMES_SQL + where + " ORDER BY s.dip_deg DESC, s.ore_width_m DESC", label=label)
    for row in rows:
        row["status"] = row["status"] or NOT_ANALYSED
        row["stale"] = None if row["stale"] is None else bool(row["stale"])
        row["last_analysed_utc"] = utc_text(row["last_analysed_utc"])
    return rows


def list_schemes(session: Session) -> Section:
    """One row per scheme: dip [deg], width [m], tests, the default fit's status, z_L and its source."""
    rows = _scheme_rows(session)
    return Section("schemes", SCHEME_COLUMNS, tuple(tuple(r[c] for c in SCHEME_COLUMNS) for r in rows))


# --- the details ----------------------------------------------------------------------

def _record(title: str, row: dict) -> Section:
    return Section(title, tuple(row), (tuple(row.values()),), record=True)


def _table(title: str, rows: list[dict], columns: Sequence[str]) -> Section:
    return Section(title, tuple(columns), tuple(tuple(r.get(c) for c in columns) for r in rows))


def describe_scheme(session: Session, label: str) -> list[Section]:
    """A scheme: its summary, the default fit's parameters (value, se, 95 % interval), the fit's
    message and checks, the agreement of experimental and theoretical IEZ, and its tests."""
    rows = _scheme_rows(session, label)
    if not rows:
        known = [r["scheme"] for r in _scheme_rows(session)]
        raise CatalogError(f"no scheme {label!r}; {_close_matches(label, known)} (drawlab schemes lists them)")
    sections = [_record(f"scheme {label}", rows[0])]
    fits = _rows(session, "SELECT * FROM scheme_fit WHERE scheme = :label", label=label)
    if not fits:
        return [*sections, list_tests(session, label)]
    fit = fits[0]
    unit = fit["length_unit"]
    parameters = [dict(parameter="z_l", value=fit["z_l"], se=None, ci_low=fit["z_l_low"], ci_high=fit["z_l_high"],
                       unit=unit)]
    for name, p_unit in PARAMETERS:
        if name in fit:
            parameters.append(dict(parameter=name, value=fit[name], se=fit[f"{name}_se"],
                                   ci_low=fit[f"{name}_ci_low"], ci_high=fit[f"{name}_ci_high"],
                                   unit=p_unit.replace("L", unit)))
    sections.append(_table(f"default fit ({fit['method']}, pooled over {fit['n_tests']} tests)", parameters,
                           ("parameter", "value", "se", "ci_low", "ci_high", "unit")))
    about = {k: fit.get(k) for k in ("method", "status", "message", "failed_checks", "z_l_source", "n_markers",
                                     "n_drawn", "r_a", "r_b", "code_version") if k in fit}
    about["created_at_utc"] = utc_text(fit["created_at_utc"])
    sections.append(_record("fit", about))
    agreement = _rows(session, "SELECT height_m, n_levels, mean_distance_m, max_distance_m, overlap FROM iez_agreement "
                               "WHERE scheme = :label AND method = :method ORDER BY height_m",
                      label=label, method=fit["method"])
    sections.append(_table(f"IEZ agreement ({fit['method']})", agreement,
                           ("height_m", "n_levels", "mean_distance_m", "max_distance_m", "overlap")))
    sections.append(list_tests(session, label))
    return sections


def describe_test(session: Session, test_id: str) -> list[Section]:
    """A test: its metadata (SI units), a summary of its step masses [kg], its per-repetition
    fits and its ingest warnings (when the database keeps them)."""
    _require_labels(session)
    meta = _rows(session, """
        SELECT t.test_id, s.label AS scheme, t.repetition, t.date, t.operator, t.notes, t.length_unit, t.mass_unit,
            t.bulk_density_kg_m3, t.model_thickness_m, t.repose_angle_deg, t.scale, t.z_demarcation_m,
            t.drawpoint_width_m, ts.n_markers, ts.n_drawn, t.stale, t.content_sha256, t.source_path, t.ingested_at
        FROM test t JOIN scheme s ON s.id = t.scheme_id JOIN test_summary ts ON ts.test_id = t.test_id
        WHERE t.test_id = :test_id""", test_id=test_id)
    if not meta:
        known = [r["test_id"] for r in _rows(session, "SELECT test_id FROM test ORDER BY test_id")]
        raise CatalogError(f"no test {test_id!r}; {_close_matches(test_id, known)} (drawlab tests lists them)")
    record = meta[0]
    record["date"] = str(record["date"])
    record["stale"] = bool(record["stale"])
    record["ingested_at"] = utc_text(record.pop("ingested_at"))
    record["ingested_at_utc"] = record.pop("ingested_at")
    sections = [_record(f"test {test_id}", record)]
    masses = [r["mass_kg"] for r in _rows(session, "SELECT d.mass_kg FROM draw_step d JOIN test t ON t.id = d.test_pk "
                                                   "WHERE t.test_id = :test_id ORDER BY d.step", test_id=test_id)]
    places = _mass_decimals(session, test_id).get(test_id, 9)
    if masses:
        sections.append(_record("step masses (kg)", dict(
            n_steps=len(masses), total_kg=round(sum(masses), places), min_kg=round(min(masses), places),
            median_kg=round(statistics.median(masses), places + 1), max_kg=round(max(masses), places),
            mean_kg=round(statistics.fmean(masses), places + 2))))
    fits = _rows(session, f"SELECT {', '.join(FIT_COLUMNS)} FROM scheme_fit_all WHERE test_id = :test_id "
                          "ORDER BY method", test_id=test_id)
    sections.append(_table("fit of this repetition alone", fits, FIT_COLUMNS))
    if "test_warning" in _views(session):
        warnings = _rows(session, "SELECT kind, file, line, field, message FROM test_warning WHERE test_id = :test_id "
                                  "ORDER BY file, line, kind", test_id=test_id)
        sections.append(_table("ingest warnings", warnings, ("kind", "file", "line", "field", "message")))
    return sections


def catalog_command(read, db: str | None, fmt: str) -> int:
    """Run ``read(session)`` on a read-only session and render its sections; the exit code."""
    import sys

    from sqlalchemy.exc import SQLAlchemyError

    from pipeline.publish.tables import FORMATS, render_sections
    from pipeline.store.db import display_url, resolve_url
    from pipeline.store.readonly import read_only_engine

    if fmt not in FORMATS:
        print(f"error: unknown format {fmt!r}; known: {', '.join(FORMATS)}", file=sys.stderr)
        return 2
    url = resolve_url(db)
    try:
        engine = read_only_engine(url)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        with Session(engine) as session:
            if engine.dialect.name != "sqlite":
                session.execute(text("SET TRANSACTION READ ONLY"))
            sections = read(session)
            session.rollback()
    except CatalogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except SQLAlchemyError as exc:
        print(f"error: reading {display_url(url)} failed: {exc}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    render_sections(sections if isinstance(sections, list) else [sections], fmt)
    return 0
