"""The plan of a run: which steps must run and why, which need not and why.

Computed from content keys alone, before anything is orchestrated: a test folder's
content hash against the stored ``test.content_sha256``; a scheme's inputs hash (its
tests' hashes, the fit unit, the computing code: ``pipeline.analysis.scheme.inputs_sha256``)
against its stored fits' ``inputs_sha256``; for a grid file and the report, a cheap key of
what they are made from (the stored fit rows, the tests, the code files, the files' own
size and mtime) against the key recorded when a run last verified them
(``OUT/.drawlab_verified.json``). A step in doubt (no record, a key that differs) is
planned: its task then checks its exact key (the grid's parameter and scene key, the
report's content key) and may still skip. Reading a grid's exact key needs netCDF and the
grid modules (seconds of imports), which is why the plan keeps its own record instead.

Reads keys, never marker rows, through ``pipeline.store.readonly``'s two-method interface: on a
SQLite file the standard library's sqlite3 (no SQLAlchemy import, so ``drawlab run --plan``
starts quickly), elsewhere a SQLAlchemy session; ``make_plan_with``, the two verify keys
and ``remember_verified`` take a Session or such a Reader alike. The plan imports neither
Prefect, Alembic, numpy, matplotlib, xarray or scipy, nor SQLAlchemy on a SQLite file, and
writes nothing (``remember_verified`` is called by the run, not by the plan; ``remember_report``
by the commands that write the report outside a run, ``pipeline.run.settle``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.core.names import default_grid_name, scheme_label
from pipeline.core.provenance import code_version, combined_sha256, grid_sources, report_sources, scheme_inputs_sha256
from pipeline.labfiles.reader import TEST_FILE, TEST_FILES, RecordError, content_sha256, decode_text, find_test_folders
from pipeline.store.readonly import Reader, open_reader, reader_of, shown_url

if TYPE_CHECKING:  # SQLAlchemy loads only off the sqlite3 route (0.3 s of imports)
    from sqlalchemy.orm import Session

VERIFIED_FILE = ".drawlab_verified.json"  # in OUT: keys of the grid and report files a run checked

UNCHANGED_TEST = "already stored with identical content"
UNCHANGED_SCHEME = "inputs and code unchanged"
UNCHANGED_GRID = "fit parameters and scene unchanged"
UNCHANGED_REPORT = "results, inputs and report code unchanged"


@dataclass(frozen=True)
class PlannedStep:
    """One step for one subject: a test id (or folder name), a scheme label, or 'all'."""

    step: str  # ingest | fit | contour | grid | report
    subject: str
    reason: str  # why it must run, or why it need not
    folder: str | None = None  # ingest: the test folder
    scheme_id: int | None = None  # fit, contour, grid


@dataclass(frozen=True)
class Plan:
    todo: tuple[PlannedStep, ...] = ()
    skipped: tuple[PlannedStep, ...] = ()
    notes: tuple[str, ...] = field(default=())

    @property
    def empty(self) -> bool:
        return not self.todo

    def planned(self, step: str) -> list[PlannedStep]:
        return [s for s in self.todo if s.step == step]

    def to_dict(self) -> dict:
        return {"todo": [asdict(s) for s in self.todo], "skipped": [asdict(s) for s in self.skipped],
                "notes": list(self.notes)}

    @classmethod
    def from_dict(cls, d: dict) -> Plan:
        return cls(tuple(PlannedStep(**s) for s in d["todo"]), tuple(PlannedStep(**s) for s in d["skipped"]),
                   tuple(d.get("notes", ())))

    def describe(self) -> str:
        """The plan as text: each step to run with its reason, skipped steps counted by reason."""
        from collections import Counter

        lines = [f"plan: {len(self.todo)} step{'s' if len(self.todo) != 1 else ''} to run"
                 + ("" if self.todo else ": nothing changed")]
        for s in self.todo:
            lines.append(f"  run   {s.step:<8}{s.subject}: {s.reason}")
        for (step, reason), n in Counter((s.step, s.reason) for s in self.skipped).items():
            lines.append(f"  skip  {step:<8}x{n}: {reason}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


# --- the keys ------------------------------------------------------------------------------


def folder_key(folder: Path) -> tuple[str | None, str | None]:
    """(test_id, content hash) of a test folder as ingest computes them; None where unreadable."""
    try:
        files = {name: (folder / name).read_bytes() for name in TEST_FILES}
    except OSError:
        return None, None
    try:  # decoded as ingest decodes it: a BOM or UTF-16 file is not planned on every run
        test_id = tomllib.loads(decode_text(folder / TEST_FILE, TEST_FILE, files[TEST_FILE])).get("test_id")
    except (RecordError, tomllib.TOMLDecodeError):
        test_id = None
    return (test_id if isinstance(test_id, str) else None), content_sha256(files)


def _files_digest(paths) -> str:
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.name.encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _stat(path: Path) -> str:
    try:
        st = path.stat()
    except OSError:
        return "missing"
    return f"{st.st_size}:{st.st_mtime_ns}"  # not the inode: a copy that keeps mtimes stays checked


def _version_of(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "-"


def grid_verify_key(session: Session | Reader, scheme_id: int, path: Path) -> str:
    """What a default grid file is made from, cheaply: the scheme's default pooled fit row,
    its tests, the computing and grid code, and the file itself (size, mtime)."""
    db = reader_of(session)
    fits = db.rows("SELECT id, created_at, status FROM fit_result WHERE scheme_id = :s AND test_pk IS NULL "
                   "AND is_default ORDER BY id LIMIT 1", {"s": scheme_id})
    fit = fits[0] if fits else None
    tests = db.rows("SELECT test_id, content_sha256 FROM test WHERE scheme_id = :s ORDER BY test_id", {"s": scheme_id})
    code = _files_digest(grid_sources())
    return combined_sha256(code_version(), code, str(fit), *(f"{t}:{h}" for t, h in tests), _stat(path))


def report_verify_key(session: Session | Reader, out: Path, database: str) -> str:
    """What the report is made from, cheaply: its code, the stored rows it reads (by id and
    time), the grid files and the report's own files (size, mtime). ``database``: the
    database's URL as ``pipeline.store.db.display_url`` shows it."""
    db = reader_of(session)
    code = _files_digest(report_sources())
    tables = ["test", "scheme", "fit_result", "iez_boundary_point", "iez_comparison", "suspect_marker_row",
              "refused_input", "ingest_warning", "law_fit", "heldout_check", "marker_residual_row",
              "forecast_result", "forecast_point", "design_prediction_row",
              "stope_result", "stope_level_row"]  # every table a report section reads
    present = db.tables()
    parts = [code, _version_of("matplotlib"), _version_of("jinja2"), database]
    for table in tables:
        if table in present:  # a count and the largest id: any insert or delete changes one of them
            parts.append(f"{table}:{db.rows(f'SELECT COUNT(*), MAX(id) FROM {table}')[0]}")
    if "refused_input" in present:  # a later ingest that supersedes a refusal inserts nothing: count those
        parts.append(f"superseded:{db.rows('SELECT COUNT(superseded_at) FROM refused_input')[0]}")
    if "test" in present:  # rows as tuples: the text a SQLAlchemy Row gives too
        parts.extend(f"{r}" for r in db.rows("SELECT id, test_id, content_sha256, stale FROM test ORDER BY id"))
    if "fit_result" in present:
        parts.extend(f"{r}" for r in db.rows("SELECT id, created_at FROM fit_result ORDER BY id"))
    grids = out / "grids"
    parts.extend(f"{p.name}:{_stat(p)}" for p in sorted(grids.glob("*.nc")) if grids.is_dir())
    parts.extend(_stat(out / "report" / n) for n in ("report.html", "report.md"))
    return combined_sha256(*parts)


def read_verified(out: Path) -> dict[str, str]:
    try:
        data = json.loads((Path(out) / VERIFIED_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


# --- the plan ------------------------------------------------------------------------------


def _stored(db: Reader | None, sql: str, params: dict | None = None) -> list:
    return [] if db is None else db.rows(sql, params)


def make_plan_with(session: Session | Reader | None, data: Path | None, out: Path, database: str, *,
                   unit: str = "dm", force: bool = False, grids: bool = True, report: bool = True,
                   laws: tuple[str, ...] | None = None) -> Plan:
    """The plan through ``session``, a Session or a ``pipeline.store.readonly.Reader`` (None: no
    database yet, so everything runs); reads only. ``database``: the URL as
    ``pipeline.store.db.display_url`` shows it (part of the report's key). ``laws``: the flow
    laws to compare (None: all), part of a scheme's inputs key.

    ``data`` None: the stored tests only (no ingest steps), as after an ingest."""
    db = reader_of(session)
    out = Path(out)
    todo: list[PlannedStep] = []
    skipped: list[PlannedStep] = []
    stored_tests = dict(_stored(db, "SELECT test_id, content_sha256 FROM test"))
    for folder in find_test_folders([Path(data)] if data is not None else []):
        test_id, sha = folder_key(folder)
        if test_id is not None and stored_tests.get(test_id) == sha:
            skipped.append(PlannedStep("ingest", test_id, UNCHANGED_TEST, str(folder)))
            continue
        why = ("new test" if test_id not in stored_tests else "content changed") if test_id else \
            "unreadable here: ingest checks it"
        todo.append(PlannedStep("ingest", test_id or folder.name, why, str(folder)))
    notes = []
    if todo:
        notes.append("schemes are planned again after the tests are ingested")
    schemes = _stored(db, "SELECT id, dip_deg, ore_width_m FROM scheme ORDER BY dip_deg DESC, ore_width_m DESC")
    hashes: dict[int, list[str]] = {}
    for sid, sha in _stored(db, "SELECT scheme_id, content_sha256 FROM test"):
        hashes.setdefault(sid, []).append(sha)
    fitted = dict(_stored(db, "SELECT scheme_id, MIN(inputs_sha256) FROM fit_result GROUP BY scheme_id"))
    default_status = dict(_stored(db, "SELECT scheme_id, status FROM fit_result "
                                           "WHERE test_pk IS NULL AND is_default"))
    verified = read_verified(out)
    for sid, dip, width in schemes:
        label = scheme_label(dip, width)
        stored = fitted.get(sid)
        if force or stored != scheme_inputs_sha256(hashes.get(sid, []), unit, laws):
            why = "--force" if force else ("not analysed yet" if stored is None else "tests, fit unit, laws or code changed")
            todo.append(PlannedStep("fit", label, why, scheme_id=sid))
            if grids:
                todo.append(PlannedStep("grid", label, "after its fit", scheme_id=sid))
            continue
        skipped.extend(PlannedStep(s, label, UNCHANGED_SCHEME, scheme_id=sid) for s in ("fit", "contour"))
        if not grids:
            continue
        status = default_status.get(sid)
        if status is None or status == "failed":
            skipped.append(PlannedStep("grid", label, "no default fit" if status is None else "default fit failed",
                                       scheme_id=sid))
            continue
        path = out / "grids" / default_grid_name(dip, width)
        key = f"grid:{path.name}"
        if key in verified and verified[key] == grid_verify_key(db, sid, path):
            skipped.append(PlannedStep("grid", label, UNCHANGED_GRID, scheme_id=sid))
        else:
            todo.append(PlannedStep("grid", label, "no grid file yet" if not path.exists()
                                    else "not checked since its fit, tests or code changed", scheme_id=sid))
    if report:
        if todo:
            todo.append(PlannedStep("report", "all", "after the steps above"))
        elif db is not None and verified.get("report") == report_verify_key(db, out, database):
            skipped.append(PlannedStep("report", "all", UNCHANGED_REPORT))
        else:
            todo.append(PlannedStep("report", "all", "not checked since its inputs changed"))
    return Plan(tuple(todo), tuple(skipped), tuple(notes))


def make_plan(db_url: str, data: Path | None, out: Path, *, untouched: bool = False, sqlalchemy: bool = False,
              **options) -> Plan:
    """The plan for ``drawlab run`` on the database at ``db_url``, opened read-only
    (``pipeline.store.readonly.open_reader``: sqlite3 on a plain SQLite file URL, no SQLAlchemy import).

    ``untouched``: not a byte written next to the database either (``drawlab run --plan``).
    ``sqlalchemy``: read through SQLAlchemy whatever the URL (the same plan: the tests say so).
    """
    database = shown_url(db_url)
    try:
        reader = open_reader(db_url, untouched=untouched, sqlalchemy=sqlalchemy)
    except FileNotFoundError:  # no database file yet: everything is to be done
        return make_plan_with(None, data, out, database, **options)
    with reader:
        return make_plan_with(reader if "test" in reader.tables() else None, data, out, database, **options)


def remember_verified(session: Session | Reader, out: Path, database: str, steps) -> None:
    """Record the keys of the grid files and the report a run has just checked (steps that
    ran or were skipped by their task), so the next plan can skip them without a task."""
    db = reader_of(session)
    out = Path(out)
    verified = read_verified(out)
    out.mkdir(parents=True, exist_ok=True)
    schemes = {scheme_label(d, w): (i, d, w) for i, d, w in db.rows("SELECT id, dip_deg, ore_width_m FROM scheme")}
    for s in steps:
        if s.step == "grid" and s.subject in schemes:
            sid, dip, width = schemes[s.subject]
            path = out / "grids" / default_grid_name(dip, width)
            key = f"grid:{path.name}"
            if s.status in ("ran", "skipped") and path.exists():
                verified[key] = grid_verify_key(db, sid, path)
            else:
                verified.pop(key, None)
    for s in steps:
        if s.step == "report":
            if s.status in ("ran", "skipped"):
                verified["report"] = report_verify_key(db, out, database)
            else:
                verified.pop("report", None)
    _write_verified(out, verified)


def remember_report(db_url: str, out: Path) -> None:
    """Record the report under ``out`` as checked against the database at ``db_url`` now: what a
    command that has just written it does (``drawlab report``, and ``drawlab forecast``,
    which renews it), so the next run's plan skips it while nothing it reads changes.
    ``db_url`` as ``drawlab run`` names the database (``pipeline.run.launch.run_url``)."""
    out = Path(out)
    with open_reader(db_url) as reader:
        key = report_verify_key(reader, out, shown_url(db_url))
    verified = read_verified(out)
    verified["report"] = key
    _write_verified(out, verified)


def _write_verified(out: Path, verified: dict[str, str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    path = out / VERIFIED_FILE
    from pipeline.core.tempfiles import temporary_name

    tmp = temporary_name(path)
    try:
        tmp.write_text(json.dumps(verified, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_last_run(out: Path, text_: str) -> None:
    """``OUT/report/last_run.txt``: the run-specific facts the report itself leaves out."""
    from pipeline.core.tempfiles import temporary_name
    from pipeline.store.runlog import LAST_RUN_FILE

    path = Path(out) / "report" / LAST_RUN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        tmp.write_text(text_, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def scheme_fit_rows(session: Session) -> list[dict]:
    """Rows of the ``scheme_fit`` view (one per scheme: its default pooled fit), steepest and widest first."""
    from sqlalchemy import text

    result = session.execute(text("SELECT * FROM scheme_fit ORDER BY dip_deg DESC, ore_width_m DESC"))
    return [dict(row._mapping) for row in result]


_REVISION = re.compile(r"^(down_revision|revision)\b[^=\n]*=\s*['\"]?([\w]+)?['\"]?", re.MULTILINE)


def at_head_without_alembic(engine) -> bool:
    """True when the database's ``alembic_version`` names the one head among the migration
    files (read as text: Alembic itself costs a third of a second of imports); False when
    in doubt, so the caller migrates through Alembic."""
    import migrations

    revisions, parents = set(), set()
    for path in (Path(migrations.__file__).parent / "versions").glob("*.py"):
        found = dict((k, v) for k, v in _REVISION.findall(path.read_text(encoding="utf-8")))
        if "revision" not in found:
            return False
        revisions.add(found["revision"])
        if found.get("down_revision") and found["down_revision"] != "None":
            parents.add(found["down_revision"])
    heads = revisions - parents
    from sqlalchemy import text

    try:
        with engine.connect() as connection:
            stored = connection.execute(text("SELECT version_num FROM alembic_version")).scalars().all()
    except Exception:  # no such table: a new database
        return False
    return len(heads) == 1 and stored == list(heads)
