"""What the report shows, read from the SQL views through a session: plain rows and numbers.

No HTML, no figures: ``load_report_data(session, ...)`` returns a ``ReportData`` of dicts
and numpy arrays; ``read_report_data(url, ...)`` opens the database read-only for it.

Units: model lengths in the fits' length unit (``fit_result.length_unit``, default dm);
the paper's Table 1 states no unit and is read in dm (``PAPER_LENGTH_UNIT``, the reading
the sample data assume, see sample_data/README.md and docs/theory.md).
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import inspect, text

from pipeline.core.units import LENGTH_UNITS_M
from pipeline.store.db import display_url

PAPER_LENGTH_UNIT = "dm"
#: Table 1 of Zhang, Tao & Zhu: dip_deg, width_cm, alpha, beta, r_a, alpha1, beta1, f, r_b
PAPER_TABLE1 = (
    (55, 40, 1.427, 0.663, 0.955, 0.420, 1.027, 3.40, 0.989),
    (55, 32, 1.039, 2.494, 0.947, 0.481, 0.982, 3.59, 0.969),
    (55, 24, 1.151, 1.523, 0.935, 0.326, 0.974, 3.51, 0.973),
    (55, 16, 0.685, 5.761, 0.990, 0.234, 0.955, 3.02, 0.993),
    (50, 40, 1.418, 0.683, 0.952, 0.479, 0.969, 2.64, 0.955),
    (45, 40, 1.334, 0.960, 0.910, 0.468, 0.864, 2.92, 0.964),
)
LIST_LIMIT = 50  # rows of refused inputs, warnings, suspect markers shown

WARNING_COLUMNS = ("scheme", "test_id", "kind", "file", "line", "field", "message")
SUSPECT_COLUMNS = ("scheme", "test_id", "marker_id", "kind", "recorded_step", "expected_step_low",
                   "expected_step_high", "probability")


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
    laws: list[dict] = field(default_factory=list)  # model_comparison rows (none before schema 0004)
    validation: list[dict] = field(default_factory=list)  # scheme_validation rows (none before schema 0005)
    preferred_law: dict | None = None  # the preferred law when not two_zone: model, estimate {name: value}, unit
    design: list[dict] = field(default_factory=list)  # design_prediction rows (drawlab design; none before 0007)
    walls_m: tuple[float | None, float | None] = (None, None)  # (footwall_x0, hanging_wall_x0) the tests record [m]
    residual_check: str | None = None  # the check ``residuals``'s message when it failed
    misfit_markers: int = 0  # suspect markers the check relabelled as the model's misfit

    @property
    def unit(self) -> str:
        return self.fit["length_unit"]

    @property
    def ok(self) -> bool:
        return self.fit["status"] == "ok"

    @property
    def usable(self) -> bool:
        """Figures can be drawn: the fit did not fail and has parameters."""
        return self.fit["status"] != "failed" and self.fit["alpha"] is not None


@dataclass
class ReportData:
    database: str
    schemes: list[SchemeReport]
    tests: list[dict]
    refused: list[dict]
    code_versions: list[dict]
    grid_files: list[Path]
    generated_at: str
    warnings: list[dict] | None = None  # None: the database has no test_warning view
    suspects: list[dict] | None = None  # None: no suspect_marker view
    counts: dict[str, int] = field(default_factory=dict)  # all rows of a listed view, not just those shown
    forecasts: list[dict] | None = None  # forecast_summary rows, each with its "curve"; None: no such view
    stopes: list[dict] | None = None  # stope_summary rows, each with its "levels" (stope_level); None: no such view


def _rows(session, sql: str) -> list[dict]:
    return [dict(row._mapping) for row in session.execute(text(sql))]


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


def _quantile_residuals(session, label: str, unit: str) -> dict | None:
    """The pooled fit's randomized quantile residuals of every marker (view marker_residual), levels in ``unit``."""
    got = _optional_view(session, "marker_residual", ("z0_m", "step", "residual", "heldout_residual"),
                         "test_id, marker_id", "scheme = '" + label.replace("'", "''") + "'", limit=None)
    if not got:
        return None
    col = {k: [r[k] for r in got] for k in ("z0_m", "step", "residual", "heldout_residual")}
    as_float = lambda v: np.array([np.nan if x is None else x for x in v], float)  # noqa: E731
    return dict(level=as_float(col["z0_m"]) / LENGTH_UNITS_M[unit], residual=as_float(col["residual"]),
                drawn=np.array([s is not None for s in col["step"]]), heldout=as_float(col["heldout_residual"]))


def _residuals(session, scheme_id: int, fit: dict) -> dict:
    """Observed ln(step midpoint) of drawn markers and the fitted ln Q0, in the fit's unit
    (databases before schema 0005, which have no quantile residuals)."""
    from pipeline.model.theory import TwoZoneParams, log_discharge
    from pipeline.store.analysis import load_scheme

    data = load_scheme(session, scheme_id, fit["length_unit"])
    obs = data.observations
    params = TwoZoneParams(fit["alpha"], fit["beta"], fit["alpha1"], fit["beta1"], fit["f"], fit["z_l"],
                           data.dip_deg)
    drawn = obs.drawn
    return dict(level=obs.z[drawn], observed=obs.ln_midpoint()[drawn],
                fitted=log_discharge(obs.x[drawn], obs.z[drawn], params))


def _preferred_laws(session) -> list[dict]:
    """Per scheme whose preferred law is not two_zone, or whose two_zone the data cannot tell
    from another law: that law's estimates (table law_fit)."""
    import json

    inspector = inspect(session.connection())
    if "law_fit" not in inspector.get_table_names():
        return []
    chosen = "lf.preferred = TRUE"
    if "indistinct_from" in {c["name"] for c in inspector.get_columns("law_fit")}:
        chosen = "(lf.preferred = TRUE OR lf.indistinct_from = 'two_zone')"
    got = _rows(session, "SELECT s.label AS scheme, lf.model AS model, lf.parameters AS parameters, "
                         "lf.length_unit AS length_unit FROM law_fit lf JOIN scheme s ON s.id = lf.scheme_id "
                         f"WHERE {chosen} AND lf.model <> 'two_zone' ORDER BY lf.bic")
    return [dict(scheme=r["scheme"], model=r["model"], unit=r["length_unit"],
                 estimate={k: v["estimate"] for k, v in json.loads(r["parameters"]).items()}) for r in got]


def _same_scheme(row: dict, fit: dict) -> bool:
    return math.isclose(row["dip_deg"], fit["dip_deg"]) and math.isclose(row["ore_width_m"], fit["ore_width_m"])


def _optional_view(session, name: str, columns: tuple[str, ...], order: str, where: str = "TRUE",
                   counts: dict | None = None, limit: int | None = LIST_LIMIT) -> list[dict] | None:
    """Up to ``limit`` rows of a view that older databases lack (None when it is not there).

    ``counts[name]`` gets the number of all its rows.
    """
    inspector = inspect(session.connection())
    if name not in {*inspector.get_view_names(), *inspector.get_table_names()}:
        return None
    if counts is not None:
        counts[name] = session.execute(text(f"SELECT COUNT(*) FROM {name} WHERE {where}")).scalar_one()
    tail = f" LIMIT {int(limit)}" if limit is not None else ""
    return _rows(session, f"SELECT {', '.join(columns)} FROM {name} WHERE {where} ORDER BY {order}{tail}")


_REFUSAL_KEY = "test_id, path, file, line, field, reason"


def _current_refusals(session, counts: dict[str, int]) -> list[dict]:
    """Up to ``LIST_LIMIT`` refusals no later ingest superseded, newest first, each once with
    ``times``, how often it was recorded; ``counts["refused_superseded"]``: the refusals that
    later ingests answered (kept in ``refused_input``; before schema 0014 every one is current)."""
    columns = {c["name"] for c in inspect(session.connection()).get_columns("refused_input")}
    current = "COUNT(superseded_at) < COUNT(*)" if "superseded_at" in columns else "TRUE"
    superseded = "COUNT(superseded_at) = COUNT(*)" if "superseded_at" in columns else "FALSE"
    counts["refused_superseded"] = session.execute(text(
        f"SELECT COUNT(*) FROM (SELECT 1 FROM refused_input GROUP BY {_REFUSAL_KEY} HAVING {superseded}) g"
    )).scalar_one()
    return _rows(session, f"SELECT {_REFUSAL_KEY}, MAX(refused_at) AS last_refused_at, COUNT(*) AS times "
                          f"FROM refused_input GROUP BY {_REFUSAL_KEY} HAVING {current} "
                          f"ORDER BY MAX(refused_at) DESC LIMIT {LIST_LIMIT}")


def _walls(session) -> dict[str, tuple[float | None, float | None]]:
    """Per scheme label: (footwall_x0, hanging_wall_x0) [m], the mean of the tests that record
    them (nothing before schema 0008)."""
    if "footwall_x0_m" not in {c["name"] for c in inspect(session.connection()).get_columns("test")}:
        return {}
    rows = _rows(session, "SELECT s.label AS scheme, AVG(t.footwall_x0_m) AS footwall, "
                          "AVG(t.hanging_wall_x0_m) AS hanging FROM test t JOIN scheme s ON s.id = t.scheme_id "
                          "GROUP BY s.label")
    return {r["scheme"]: (r["footwall"], r["hanging"]) for r in rows}


def _scheme_reports(session) -> list[SchemeReport]:
    from pipeline.core.names import scheme_label

    fits = _rows(session, "SELECT * FROM scheme_fit ORDER BY dip_deg DESC, ore_width_m DESC")
    per_rep = _rows(session, "SELECT * FROM scheme_fit_all WHERE test_id IS NOT NULL ORDER BY repetition, test_id")
    points = _rows(session, "SELECT * FROM iez_point WHERE test_id IS NULL ORDER BY height_m, z_m")
    agreement = _rows(session, "SELECT * FROM iez_agreement ORDER BY height_m")
    laws = _optional_view(session, "model_comparison", ("*",), "scheme, bic", limit=None) or []
    checks = _optional_view(session, "scheme_validation", ("*",), "scheme, model", limit=None) or []
    preferred = {}
    for r in _preferred_laws(session):  # the lowest BIC first
        preferred.setdefault(r["scheme"], r)
    design = _optional_view(session, "design_prediction", ("*",), "scheme, layout, parameter", limit=None) or []
    ids = {(r["dip_deg"], r["ore_width_m"]): r["id"] for r in _rows(session, "SELECT * FROM scheme")}
    walls = _walls(session)
    misfits = {r["scheme"]: r["n"] for r in _rows(
        session, "SELECT scheme, COUNT(*) AS n FROM suspect_marker WHERE is_default = TRUE AND kind = 'misfit' "
        "GROUP BY scheme")} if "suspect_marker" in inspect(session.connection()).get_view_names() else {}
    schemes = []
    for fit in fits:
        mine = [p for p in points if _same_scheme(p, fit)]
        scheme = SchemeReport(
            scheme_label(fit["dip_deg"], fit["ore_width_m"]), fit["dip_deg"], fit["ore_width_m"], fit,
            [r for r in per_rep if _same_scheme(r, fit) and r["method"] == fit["method"]],
            paper_values(fit["dip_deg"], fit["ore_width_m"]),
            _boundaries([p for p in mine if p["source"] == "experimental"], fit["length_unit"]),
            _boundaries([p for p in mine if p["source"] == "theoretical" and p["method"] == fit["method"]],
                        fit["length_unit"]),
            agreement=[a for a in agreement if _same_scheme(a, fit) and a["method"] == fit["method"]],
            laws=[row for row in laws if row["scheme"] == fit.get("scheme")],
            validation=[row for row in checks if row["scheme"] == fit.get("scheme")],
            preferred_law=preferred.get(fit.get("scheme")),
            design=[row for row in design if row["scheme"] == fit.get("scheme")],
        )
        scheme.walls_m = walls.get(fit.get("scheme"), (None, None))
        scheme.misfit_markers = misfits.get(fit.get("scheme"), 0)
        if scheme.usable:
            scheme.residuals = _quantile_residuals(session, fit["scheme"], fit["length_unit"])
        if scheme.usable and scheme.residuals is None and (fit["dip_deg"], fit["ore_width_m"]) in ids:
            scheme.residuals = _residuals(session, ids[(fit["dip_deg"], fit["ore_width_m"])], fit)
        schemes.append(scheme)
    return schemes


def test_source(operator: str | None, notes: str | None) -> str:
    """Whether a test was simulated, and by what, from its test.toml's operator and notes:
    'DEM twin, LAMMPS 20250722' (``drawlab simulate --engine dem``), 'flow law simulation'
    (``drawlab simulate``, the model engine), else 'lab'."""
    import re

    operator, notes = (operator or "").strip(), notes or ""
    if operator.startswith("drawlab simulate --engine dem") or notes.startswith("DEM twin"):
        version = re.search(r"LAMMPS (\d+)", notes)
        return f"DEM twin, LAMMPS {version.group(1) if version else '?'}"
    if operator.startswith("drawlab simulate"):
        return "flow law simulation"
    return "lab"


def _with_sources(session, tests: list[dict]) -> list[dict]:
    """The test_summary rows, each with its ``source`` (``test_source`` of table test)."""
    sources = {r["test_id"]: test_source(r["operator"], r["notes"])
               for r in _rows(session, "SELECT test_id, operator, notes FROM test")}
    for row in tests:
        row["source"] = sources.get(row["test_id"], "lab")
    return tests


def load_report_data(session, database: str, grids_dir: Path | None = None) -> ReportData:
    """Everything the report shows, read through ``session`` (never written to)."""
    counts: dict[str, int] = {}
    return ReportData(
        database=database,
        schemes=_scheme_reports(session),
        tests=_with_sources(session, _rows(session, "SELECT * FROM test_summary ORDER BY dip_deg DESC, ore_width_m DESC, "
                                                    "repetition")),
        refused=_current_refusals(session, counts),
        code_versions=_rows(session, "SELECT code_version, COUNT(*) AS fits, MIN(created_at_utc) AS first_fit, "
                                     "MAX(created_at_utc) AS last_fit FROM scheme_fit_all GROUP BY code_version "
                                     "ORDER BY MAX(created_at_utc) DESC"),
        grid_files=sorted(Path(grids_dir).glob("*.nc")) if grids_dir and Path(grids_dir).is_dir() else [],
        generated_at=dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        warnings=_optional_view(session, "test_warning", WARNING_COLUMNS, "scheme, test_id, file, line",
                                counts=counts),
        suspects=_optional_view(session, "suspect_marker", SUSPECT_COLUMNS, "scheme, test_id, marker_id",
                                "is_default = TRUE", counts),  # the default fit's suspects, as in Table 1
        counts=counts,
        forecasts=_forecasts(session),
        stopes=_stopes(session),
    )


FORECAST_CURVE_COLUMNS = ("drawn", "drawn_mass_kg", "recovery", "dilution", "waste_fraction", "iez_area",
                          "recovery_p05", "recovery_p95", "dilution_p05", "dilution_p95")


def _forecasts(session) -> list[dict] | None:
    """Every stored forecast (view forecast_summary) with its curve as arrays (NULL bands: NaN)."""
    rows = _optional_view(session, "forecast_summary", ("*",), "geometry, dip_deg DESC, ore_width_m DESC",
                          limit=None)
    if rows is None:
        return None
    points = _rows(session, f"SELECT scheme, geometry, {', '.join(FORECAST_CURVE_COLUMNS)} FROM forecast_curve "
                            "ORDER BY scheme, geometry, drawn")
    for row in rows:
        mine = [p for p in points if p["scheme"] == row["scheme"] and p["geometry"] == row["geometry"]]
        row["curve"] = {c: np.array([np.nan if p[c] is None else p[c] for p in mine], dtype=float)
                        for c in FORECAST_CURVE_COLUMNS}
    return rows


STOPE_LEVEL_COLUMNS = ("sublevel", "drift_offset", "drawn", "reached_cutoff", "recovery", "dilution", "recovery_cum",
                       "dilution_cum", "recovery_cum_p05", "recovery_cum_p95", "ore_left", "ore_left_footwall")


def _stopes(session) -> list[dict] | None:
    """Every stored stope (view stope_summary) with its sublevels (view stope_level)."""
    rows = _optional_view(session, "stope_summary", ("*",), "layout, dip_deg DESC, ore_width_m DESC", limit=None)
    if rows is None:
        return None
    levels = _rows(session, f"SELECT scheme, layout, {', '.join(STOPE_LEVEL_COLUMNS)} FROM stope_level "
                            "ORDER BY scheme, layout, sublevel")
    for row in rows:
        row["levels"] = [lv for lv in levels if lv["scheme"] == row["scheme"] and lv["layout"] == row["layout"]]
    return rows


def read_report_data(url: str, grids_dir: Path | None = None) -> ReportData:
    """``load_report_data`` in a read-only transaction on the database at ``url``."""
    from sqlalchemy.orm import Session

    from pipeline.store.readonly import read_only_engine

    engine = read_only_engine(url)
    try:
        with Session(engine) as session:  # closed without a commit: rolled back
            if engine.dialect.name != "sqlite":
                session.execute(text("SET TRANSACTION READ ONLY"))
            return load_report_data(session, display_url(url), grids_dir)
    finally:
        engine.dispose()
