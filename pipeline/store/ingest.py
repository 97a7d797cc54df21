"""Store validated test folders in the database, each test in its own transaction.

A test is stored whole or not at all. Identical content already stored is skipped;
other content under a stored ``test_id`` is refused unless ``replace=True``. Every
refusal is reported in one line and recorded in ``refused_input``, where it stays: a later
ingest of the same folder (whatever its outcome), or a later store of the same test id,
marks it superseded (``superseded_at``) instead of deleting it. A stored test's
plausibility warnings (``pipeline.labfiles.plausibility``, plus a repetition number used twice in
one scheme) are stored with it in ``ingest_warning``, in the same transaction, and
printed one line each after the test's line; they never refuse a test. Masses in kg,
lengths in m (converted by ``pipeline.labfiles.reader``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Literal, get_args

from sqlalchemy import Engine, Table, bindparam, delete, func, insert, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from models import DrawStep, Marker, RefusedInput, Scheme, Test, TestWarning, scheme_label
from models.tables import utc_now
from pipeline.labfiles.plausibility import PlausibilityWarning, StoredScale, check_test, unit_slips
from pipeline.labfiles.reader import TEST_FILE, RecordError, TestRecord, find_test_folders, read_test_folder
from pipeline.store.db import session_factory

Status = Literal["stored", "replaced", "skipped", "refused"]
Echo = Callable[[str], object]


@dataclass(frozen=True)
class IngestOutcome:
    """What happened to one test folder (or one path given that is not usable)."""

    test_id: str | None
    path: Path
    status: Status
    message: str
    warnings: tuple[str, ...] = ()  # one line each, stored in ingest_warning


_TESTS = Test.__table__
_SCHEMES = Scheme.__table__
_SELECT_TEST = select(_TESTS.c.id, _TESTS.c.content_sha256, _TESTS.c.source_path).where(
    _TESTS.c.test_id == bindparam("test_id")
)
# by label: the label is unique too, and two dips that differ past its 6 significant
# digits (45 and 45.0000001) are one scheme, not a unique-key violation
_SELECT_SCHEME = select(_SCHEMES.c.id, _SCHEMES.c.dip_deg, _SCHEMES.c.ore_width_m).where(
    _SCHEMES.c.label == bindparam("label")
)
_WARNINGS = TestWarning.__table__
_SELECT_SAME_REPETITION = (
    select(_TESTS.c.test_id)
    .where(
        _TESTS.c.scheme_id == bindparam("scheme_id"),
        _TESTS.c.repetition == bindparam("repetition"),
        _TESTS.c.id < bindparam("test_pk"),
    )
    .order_by(_TESTS.c.id)
)


def _print_err(message: str) -> None:
    print(message, file=sys.stderr)


def ingest_paths(
    engine: Engine,
    paths: Iterable[Path | str],
    *,
    replace: bool = False,
    echo: Echo = print,
    echo_err: Echo = _print_err,
    source_root: Path | str | None = None,
) -> list[IngestOutcome]:
    """Ingest every test folder under ``paths``; one line per test, then a summary line.

    ``source_root``: store ``test.source_path`` relative to it (else absolute).
    Each plausibility warning is one ``echo`` line after its test's line.
    """
    outcomes: list[IngestOutcome] = []
    seen: set[Path] = set()
    with session_factory(engine)() as session:
        for path in map(Path, paths):
            if not path.exists():
                outcome = _refuse(session, RecordError(path, None, None, None, "no such file or folder"))
                outcomes.append(outcome)
                echo_err(outcome.message)
                continue
            with session.begin():  # the path is there now: its "no such file" refusals are answered
                supersede_refusals(session, path)
            folders = list(find_test_folders([path]))
            if not folders:
                echo_err(f"warning: no test folders (with {TEST_FILE}) under {path}")
            for folder in folders:
                if (real := folder.resolve()) in seen:
                    continue
                seen.add(real)
                source_path = _source_path(real, source_root)
                outcome = ingest_folder(session, folder, replace=replace, source_path=source_path)
                outcomes.append(outcome)
                (echo_err if outcome.status == "refused" else echo)(outcome.message)
                for line in outcome.warnings:
                    echo(line)
    counts = {status: sum(o.status == status for o in outcomes) for status in get_args(Status)}
    echo(", ".join(f"{n} {status}" for status, n in counts.items()))
    return outcomes


def ingest_folder(
    session: Session,
    folder: Path,
    *,
    replace: bool = False,
    source_path: str | None = None,
) -> IngestOutcome:
    """Read, validate and store one test folder in one transaction of ``session``.

    ``session`` must not be in a transaction; it is left without one. ``source_path``
    is stored as ``test.source_path`` (default: the folder's absolute path).
    """
    try:
        record = read_test_folder(folder)
    except RecordError as err:
        return _refuse(session, err)
    except Exception as err:  # a reader bug must not stop the batch nor store anything
        reason = f"could not be read ({type(err).__name__}: {err}); please report this bug"
        return _refuse(session, RecordError(folder, None, None, None, reason))
    source_path = source_path or str(folder.resolve())
    for attempt in (1, 2):
        try:
            with session.begin():
                status, message, warnings = store_record(
                    session, record, replace=replace, source_path=source_path
                )
                supersede_refusals(session, folder, record.test_id if status != "skipped" else None)
            lines = tuple(w.describe(record.test_id) for w in warnings)
            return IngestOutcome(record.test_id, folder, status, message, lines)
        except RecordError as err:
            return _refuse(session, err)
        except IntegrityError:  # another process stored the same test or scheme meanwhile
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def store_record(
    session: Session, record: TestRecord, *, replace: bool = False, source_path: str | None = None
) -> tuple[Status, str, list[PlausibilityWarning]]:
    """Store ``record`` in ``session`` (no commit). Returns (status, message, warnings stored).

    Raises ``RecordError`` when the test id is stored with other content and not ``replace``.
    A stored or replaced test gets its plausibility warnings stored too (replacing those
    it had).
    """
    existing = session.execute(_SELECT_TEST, {"test_id": record.test_id}).one_or_none()
    if existing is not None and existing.content_sha256 == record.content_sha256:
        return "skipped", f"skipped {record.test_id}: already stored with identical content", []
    if existing is not None and not replace:
        raise RecordError(
            record.path,
            TEST_FILE,
            None,
            "test_id",
            f"test {record.test_id} is already stored with other content (from {existing.source_path});"
            " use --replace to replace it",
            test_id=record.test_id,
        )
    scheme_id, joined = _get_or_add_scheme(session, record.dip_deg, record.ore_width_m)
    fields = _test_fields(record, scheme_id, source_path or str(record.path.resolve()))
    if existing is None:
        test_pk = session.execute(insert(_TESTS), fields).inserted_primary_key[0]
        status: Status = "stored"
    else:
        test_pk = existing.id
        session.execute(delete(Marker.__table__).where(Marker.test_pk == test_pk))
        session.execute(delete(DrawStep.__table__).where(DrawStep.test_pk == test_pk))
        session.execute(delete(_WARNINGS).where(_WARNINGS.c.test_pk == test_pk))
        update_test = update(_TESTS).where(_TESTS.c.id == test_pk)
        session.execute(update_test, {**fields, "ingested_at": utc_now()})
        mark_stale(session, [record.test_id])
        status = "replaced"
    _insert_markers(session, test_pk, record)
    _insert_draws(session, test_pk, record)
    warnings = [*check_test(record), *joined, *_duplicate_repetition(session, record, scheme_id, test_pk),
                *_unit_slips(session, record, scheme_id, test_pk)]
    if warnings:
        rows = [{"test_pk": test_pk, "kind": w.kind, "file": w.file, "line": w.line, "field": w.field,
                 "message": w.message} for w in warnings]
        session.execute(insert(_WARNINGS), rows)
    total = float(record.cumulative_mass_kg[-1])
    message = (
        f"{status} {record.test_id}: {record.n_markers} markers ({record.n_drawn} drawn), "
        f"{record.n_steps} draw steps, {total:.3f} kg"
    )
    if status == "replaced":
        message += "; its derived results are marked stale"
    if warnings:
        message += f"; {len(warnings)} plausibility warning{'s' if len(warnings) > 1 else ''}"
    return status, message, warnings



def _duplicate_repetition(
    session: Session, record: TestRecord, scheme_id: int, test_pk: int
) -> list[PlausibilityWarning]:
    """A warning when a test of the scheme stored earlier has this test's repetition number
    (the warning belongs to the later test: replacing the earlier one raises none)."""
    parameters = {"scheme_id": scheme_id, "repetition": record.repetition, "test_pk": test_pk}
    others = session.execute(_SELECT_SAME_REPETITION, parameters).scalars().all()
    if not others:
        return []
    reason = (
        f"repetition {record.repetition} is also that of {', '.join(others)} in the same scheme"
        " (a copied test.toml?)"
    )
    return [PlausibilityWarning("duplicate_repetition", reason, TEST_FILE, None, "repetition")]




_TOTAL_MASS = (select(func.max(DrawStep.__table__.c.cumulative_mass_kg))
               .where(DrawStep.__table__.c.test_pk == _TESTS.c.id).scalar_subquery())
_TOP_MARKER = select(func.max(Marker.__table__.c.z0_m)).where(Marker.__table__.c.test_pk == _TESTS.c.id).scalar_subquery()
_SELECT_SCALES = (select(_TESTS.c.test_id, _SCHEMES.c.label, _TOTAL_MASS, _TOP_MARKER)
                  .join(_SCHEMES, _SCHEMES.c.id == _TESTS.c.scheme_id).where(_TESTS.c.id != bindparam("test_pk")))


def _unit_slips(session: Session, record: TestRecord, scheme_id: int, test_pk: int) -> list[PlausibilityWarning]:
    """``unit_slip`` warnings against the stored tests: the scheme's own, or, when it has no
    other, every test of its dip (a slipped length unit makes a scheme of its own)."""
    scales = session.execute(_SELECT_SCALES.where(_TESTS.c.scheme_id == scheme_id), {"test_pk": test_pk}).all()
    if not scales:
        dip = session.execute(select(_SCHEMES.c.dip_deg).where(_SCHEMES.c.id == scheme_id)).scalar_one()
        scales = session.execute(_SELECT_SCALES.where(_SCHEMES.c.dip_deg == dip), {"test_pk": test_pk}).all()
    label = session.execute(select(_SCHEMES.c.label).where(_SCHEMES.c.id == scheme_id)).scalar_one()
    return unit_slips(record, label, [StoredScale(*row) for row in scales])


def mark_stale(session: Session, test_ids: Iterable[str]) -> None:
    """Mark what was derived from these tests as out of date (no commit).

    For now this sets ``test.stale``; tables of derived results (fits, exports) added
    later must be flagged here too, and their producers reset ``test.stale``.
    """
    ids = list(test_ids)
    if ids:
        session.execute(update(Test.__table__).where(Test.test_id.in_(ids)).values(stale=True))


def _get_or_add_scheme(
    session: Session, dip_deg: float, ore_width_m: float
) -> tuple[int, list[PlausibilityWarning]]:
    """The id of the scheme labelled like (dip_deg, ore_width_m), added if new, and a
    warning when the stored scheme's dip or width differs from these (only past the
    label's precision)."""
    label = scheme_label(dip_deg, ore_width_m)
    row = session.execute(_SELECT_SCHEME, {"label": label}).one_or_none()
    if row is None:
        scheme = {"dip_deg": dip_deg, "ore_width_m": ore_width_m, "label": label}
        return session.execute(insert(_SCHEMES), scheme).inserted_primary_key[0], []
    if (row.dip_deg, row.ore_width_m) == (dip_deg, ore_width_m):
        return row.id, []
    field = "dip_deg" if row.dip_deg != dip_deg else "ore_width_m"
    reason = (
        f"dip {dip_deg!r} deg and ore width {ore_width_m!r} m join scheme {label}, stored as dip "
        f"{row.dip_deg!r} deg and width {row.ore_width_m!r} m (they differ only past the label's precision)"
    )
    return row.id, [PlausibilityWarning("scheme_joined", reason, TEST_FILE, None, field)]


def _test_fields(record: TestRecord, scheme_id: int, source_path: str) -> dict[str, object]:
    return {
        "test_id": record.test_id,
        "scheme_id": scheme_id,
        "repetition": record.repetition,
        "length_unit": record.length_unit,
        "mass_unit": record.mass_unit,
        "bulk_density_kg_m3": record.bulk_density_kg_m3,
        "model_thickness_m": record.model_thickness_m,
        "repose_angle_deg": record.repose_angle_deg,
        "scale": record.scale,
        "date": record.date,
        "z_demarcation_m": record.z_demarcation_m,
        "drawpoint_width_m": record.drawpoint_width_m,
        "footwall_x0_m": record.footwall_x0_m,
        "hanging_wall_x0_m": record.hanging_wall_x0_m,
        "operator": record.operator,
        "notes": record.notes,
        "content_sha256": record.content_sha256,
        "source_path": source_path,
        "stale": False,
    }


def _json_rows(extra: list[dict[str, str]] | None, n: int) -> list[str | None]:
    if extra is None:
        return [None] * n
    return [json.dumps(row, ensure_ascii=False) for row in extra]


def _bulk_insert(session: Session, table: Table, columns: tuple[str, ...], rows: list[tuple]) -> None:
    """Insert many rows (tuples in ``columns`` order) in the session's transaction.

    On SQLite the rows go to the driver as multi-row ``INSERT ... VALUES (...), (...)``
    of up to 100 rows (about 2x faster than a Core executemany of dicts, 1.5x faster than
    the driver's executemany); other databases get a Core executemany.
    """
    connection = session.connection()
    if connection.dialect.name != "sqlite":
        connection.execute(insert(table), [dict(zip(columns, row)) for row in rows])
        return
    per_statement = min(100, _SQLITE_MAX_PARAMETERS // len(columns))
    row_sql = "(" + ", ".join("?" * len(columns)) + ")"
    prefix = f"INSERT INTO {table.name} ({', '.join(columns)}) VALUES "
    cursor = connection.connection.cursor()  # the DBAPI cursor, in this same transaction
    try:
        for start in range(0, len(rows), per_statement):
            chunk = rows[start : start + per_statement]
            cursor.execute(prefix + ", ".join([row_sql] * len(chunk)), tuple(chain.from_iterable(chunk)))
    finally:
        cursor.close()


_SQLITE_MAX_PARAMETERS = 999  # the lowest limit any SQLite build has (newer ones allow 32766)
_MARKER_COLUMNS = ("test_pk", "marker_id", "x0_m", "z0_m", "step", "extra")
_DRAW_COLUMNS = ("test_pk", "step", "mass_kg", "cumulative_mass_kg", "extra")


def _insert_markers(session: Session, test_pk: int, record: TestRecord) -> None:
    n = record.n_markers
    rows = list(
        zip(
            [test_pk] * n,
            record.marker_ids,
            record.x0_m.tolist(),
            record.z0_m.tolist(),
            record.marker_steps,
            _json_rows(record.marker_extra, n),
        )
    )
    _bulk_insert(session, Marker.__table__, _MARKER_COLUMNS, rows)


def _insert_draws(session: Session, test_pk: int, record: TestRecord) -> None:
    n = record.n_steps
    rows = list(
        zip(
            [test_pk] * n,
            range(1, n + 1),
            record.draw_mass_kg.tolist(),
            record.cumulative_mass_kg.tolist(),
            _json_rows(record.draw_extra, n),
        )
    )
    _bulk_insert(session, DrawStep.__table__, _DRAW_COLUMNS, rows)


def _source_path(absolute: Path, source_root: Path | str | None) -> str:
    """``absolute`` relative to ``source_root`` when under it, else as it is."""
    if source_root is not None:
        try:
            return absolute.relative_to(Path(source_root).resolve()).as_posix()
        except ValueError:
            pass
    return str(absolute)


_REFUSALS = RefusedInput.__table__


def supersede_refusals(session: Session, path: Path, test_id: str | None = None) -> None:
    """Mark the current refusals of ``path`` (as given or resolved), and those naming
    ``test_id`` when given, as superseded by this ingest (no commit). A refusal of a copy
    elsewhere is answered by its test id only when that test is stored or replaced."""
    paths = {str(path), str(path.absolute()), str(path.resolve())}
    answered = _REFUSALS.c.path.in_(sorted(paths))
    if test_id is not None:
        answered = or_(answered, _REFUSALS.c.test_id == test_id)
    session.execute(update(_REFUSALS).where(_REFUSALS.c.superseded_at.is_(None), answered)
                    .values(superseded_at=utc_now()))


def _refuse(session: Session, err: RecordError) -> IngestOutcome:
    """Record the refusal in its own transaction, superseding the folder's earlier ones;
    the outcome's message is one line."""
    with session.begin():
        supersede_refusals(session, err.path)
        session.add(
            RefusedInput(
                test_id=err.test_id,
                path=str(err.path),
                file=err.file,
                line=err.line,
                field=err.field,
                reason=err.reason,
            )
        )
    message = f"refused {err}"
    if err.test_id:
        message += f" (folder {err.path})"
    return IngestOutcome(err.test_id, err.path, "refused", message)
