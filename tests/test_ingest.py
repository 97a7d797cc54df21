"""Ingesting test folders: stored whole or refused by name, idempotent, --replace,
safe against SIGKILL and concurrent writers, and the views' numbers."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from sqlalchemy import select, text

from models import MARKER_DISCHARGE, TEST_SUMMARY
from pipeline.labfiles.reader import RecordError, read_test_folder
from pipeline.store.db import make_engine
from pipeline.store.ingest import ingest_paths
from tests.labfiles import default_markers, write_batch, write_test_folder
from tests.test_labformat import MUTATION, mutate, valid_files

DRAWLAB_EXE = Path(sys.executable).parent / "drawlab"  # the real command line


class Lines(list):
    """Collects echoed lines."""

    def __call__(self, line: str) -> None:
        self.append(line)


def ingest(engine, *paths, **kwargs):
    out, err = Lines(), Lines()
    outcomes = ingest_paths(engine, list(paths), echo=out, echo_err=err, **kwargs)
    return outcomes, out, err


def snapshot(engine) -> dict[str, list[tuple]]:
    """Every row of the data tables, in a stable order."""
    queries = {
        "scheme": "SELECT * FROM scheme ORDER BY id",
        "test": "SELECT * FROM test ORDER BY id",
        "marker": "SELECT * FROM marker ORDER BY test_pk, marker_id",
        "draw_step": "SELECT * FROM draw_step ORDER BY test_pk, step",
    }
    with engine.connect() as connection:
        return {name: [tuple(r) for r in connection.execute(text(q))] for name, q in queries.items()}


def counts_by_test(engine) -> dict[str, tuple[int, int]]:
    """test_id -> (markers stored, draw steps stored)."""
    with engine.connect() as connection:
        rows = connection.execute(
            text(
                "SELECT t.test_id, (SELECT COUNT(*) FROM marker m WHERE m.test_pk = t.id),"
                " (SELECT COUNT(*) FROM draw_step d WHERE d.test_pk = t.id) FROM test t"
            )
        )
        return {test_id: (n_markers, n_steps) for test_id, n_markers, n_steps in rows}


def assert_sqlite_intact(url: str) -> None:
    if url.startswith("sqlite"):
        engine = make_engine(url)
        with engine.connect() as connection:
            assert connection.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
            assert connection.exec_driver_sql("PRAGMA foreign_key_check").all() == []
        engine.dispose()


def break_copy(source: Path, target: Path, test_id: str, file: str, old: str, new: str) -> Path:
    """A copy of a test folder under another test_id, with one text replacement in ``file``."""
    shutil.copytree(source, target)
    toml = target / "test.toml"
    toml.write_text(toml.read_text().replace(f'test_id = "{source.name}"', f'test_id = "{test_id}"'))
    path = target / file
    path.write_text(path.read_text().replace(old, new, 1))
    return target


# --- in-process ----------------------------------------------------------------------


def test_good_batch_is_stored(engine, tmp_path):
    folders = write_batch(tmp_path / "batch", 6)
    outcomes, out, err = ingest(engine, tmp_path / "batch")
    assert [o.status for o in outcomes] == ["stored"] * 6
    assert {o.path for o in outcomes} == set(folders)
    assert out[-1] == "6 stored, 0 replaced, 0 skipped, 0 refused" and not err
    assert all(line.startswith("stored D") for line in out[:-1])
    assert counts_by_test(engine) == {o.test_id: (12, 6) for o in outcomes}
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT COUNT(*) FROM scheme")) == 3
        stale = connection.execute(text("SELECT stale FROM test")).scalars().all()
    assert not any(stale)


def test_second_run_skips_everything_and_changes_nothing(engine, tmp_path):
    write_batch(tmp_path / "batch", 4)
    ingest(engine, tmp_path / "batch")
    before = snapshot(engine)
    outcomes, out, _ = ingest(engine, tmp_path / "batch")
    assert [o.status for o in outcomes] == ["skipped"] * 4
    assert all("already stored with identical content" in line for line in out[:-1])
    assert out[-1] == "0 stored, 0 replaced, 4 skipped, 0 refused"
    assert snapshot(engine) == before


def test_refusal_is_recorded_and_nothing_of_the_test_is_stored(engine, tmp_path):
    write_test_folder(tmp_path / "batch", "good", test_id="GOOD")
    bad_markers = "marker_id,x0,z0,step\nA,1,50,\nB,1,60,\n" + "C,1,abc,\n"
    write_test_folder(tmp_path / "batch", "bad", test_id="BAD", markers_text=bad_markers)
    outcomes, out, err = ingest(engine, tmp_path / "batch")
    assert {o.test_id: o.status for o in outcomes} == {"GOOD": "stored", "BAD": "refused"}
    assert err == [f"refused BAD: markers.csv line 4, field z0: 'abc' is not a number (folder {tmp_path / 'batch' / 'bad'})"]
    assert out[-1] == "1 stored, 0 replaced, 0 skipped, 1 refused"
    assert set(counts_by_test(engine)) == {"GOOD"}
    with engine.connect() as connection:
        refused = connection.execute(text("SELECT test_id, path, file, line, field, reason FROM refused_input")).all()
    assert [tuple(r) for r in refused] == [
        ("BAD", str(tmp_path / "batch" / "bad"), "markers.csv", 4, "z0", "'abc' is not a number")
    ]


def current_refusals(engine) -> list[tuple]:
    with engine.connect() as connection:
        return [tuple(r) for r in connection.execute(text(
            "SELECT test_id, reason FROM refused_input WHERE superseded_at IS NULL ORDER BY id"))]


def test_a_fixed_folder_ingested_again_supersedes_its_refusals_which_stay_recorded(engine, tmp_path):
    bad_markers = "marker_id,x0,z0,step\nA,1,50,\nB,1,abc,\n"
    folder = write_test_folder(tmp_path / "batch", "t1", test_id="T1", markers_text=bad_markers)
    ingest(engine, tmp_path / "batch")
    ingest(engine, folder)  # refused again, the same way: the newer refusal is the current one
    assert current_refusals(engine) == [("T1", "'abc' is not a number")]
    write_test_folder(tmp_path / "batch", "t1", test_id="T1")  # fixed
    outcomes, _, _ = ingest(engine, tmp_path / "batch")
    assert [o.status for o in outcomes] == ["stored"]
    assert current_refusals(engine) == []
    with engine.connect() as connection:  # the history stays
        assert connection.scalar(text("SELECT COUNT(*) FROM refused_input WHERE superseded_at IS NOT NULL")) == 2
    ingest(engine, tmp_path / "nowhere")
    (tmp_path / "nowhere").mkdir()
    ingest(engine, tmp_path / "nowhere")  # there now (empty): its "no such file" refusal is answered
    assert current_refusals(engine) == []


def test_a_refusal_stays_current_until_its_own_folder_or_test_id_is_ingested(engine, tmp_path):
    write_test_folder(tmp_path / "a", "t", test_id="A", markers_text="marker_id,x0,z0,step\nA,1,x,\n")
    write_test_folder(tmp_path / "b", "t", test_id="B")
    ingest(engine, tmp_path / "a", tmp_path / "b")
    assert current_refusals(engine) == [("A", "'x' is not a number")]
    write_test_folder(tmp_path / "copy", "t", test_id="A")  # fixed in a copy elsewhere: the same test id
    ingest(engine, tmp_path / "copy")
    assert current_refusals(engine) == []


def test_missing_path_and_empty_folder(engine, tmp_path):
    (tmp_path / "empty").mkdir()
    outcomes, out, err = ingest(engine, tmp_path / "nowhere", tmp_path / "empty")
    assert [o.status for o in outcomes] == ["refused"]
    assert "no such file or folder" in err[0] and "no test folders" in err[1]


def test_changed_content_is_refused_unless_replace(engine, tmp_path):
    folder = write_test_folder(tmp_path, markers=default_markers(12))
    ingest(engine, folder)
    with engine.connect() as connection:
        test_pk = connection.scalar(text("SELECT id FROM test"))
    before = snapshot(engine)
    write_test_folder(tmp_path, markers=default_markers(9), dip_deg=60.0)  # same test_id, new content
    outcomes, _, err = ingest(engine, folder)
    assert outcomes[0].status == "refused"
    assert "already stored with other content" in err[0] and "field test_id" in err[0]
    assert snapshot(engine) == before

    outcomes, out, _ = ingest(engine, folder, replace=True)
    assert outcomes[0].status == "replaced" and "marked stale" in out[0]
    assert out[-1] == "0 stored, 1 replaced, 0 skipped, 0 refused"
    assert counts_by_test(engine) == {"D55-W40-R1": (9, 6)}
    with engine.connect() as connection:
        row = connection.execute(
            text("SELECT t.id, t.stale, t.content_sha256, s.dip_deg FROM test t JOIN scheme s ON s.id = t.scheme_id")
        ).one()
    assert row.id == test_pk and row.stale  # same row: derived results keep their key
    assert row.content_sha256 == read_test_folder(folder).content_sha256 and row.dip_deg == 60.0
    outcomes, _, _ = ingest(engine, folder, replace=True)
    assert outcomes[0].status == "skipped"


def test_extra_columns_are_kept_as_json(engine, tmp_path):
    markers = "marker_id,x0,z0,step,colour,layer\nA,1,50,1,red,1\nB,2,60,,blue,2\n"
    folder = write_test_folder(tmp_path, markers_text=markers, draws_text="step,mass,who\n1,2.0,ann\n")
    ingest(engine, folder)
    with engine.connect() as connection:
        extras = connection.execute(text("SELECT extra FROM marker ORDER BY marker_id")).scalars().all()
        draw_extra = connection.scalar(text("SELECT extra FROM draw_step"))
    assert extras == ['{"colour": "red", "layer": "1"}', '{"colour": "blue", "layer": "2"}']
    assert draw_extra == '{"who": "ann"}'


def test_views_on_a_hand_made_example(engine, tmp_path):
    # masses in g, lengths in mm; density * thickness = 1000 kg/m3 * 0.5 m = 500 kg/m2
    folder = write_test_folder(
        tmp_path,
        test_id="HAND",
        mass_unit="g",
        length_unit="mm",
        bulk_density_kg_m3=1000.0,
        model_thickness=500.0,
        markers=[("A", -300.0, 50.0, 2), ("B", 0.0, 400.0, None), ("C", 10.0, 20.0, 1), ("D", 5.0, 90.0, 3)],
        draws=[(1, 1000.0), (2, 2000.0), (3, 3000.0)],
    )
    ingest(engine, folder)
    with engine.connect() as connection:
        rows = {r.marker_id: r for r in connection.execute(select(MARKER_DISCHARGE).order_by("marker_id"))}
        summary = connection.execute(select(TEST_SUMMARY)).one()
    expected = {  # marker: (step, drawn, mass_lo_kg, mass_hi_kg)
        "A": (2, 1, 1.0, 3.0),
        "B": (None, 0, 6.0, None),
        "C": (1, 1, 0.0, 1.0),
        "D": (3, 1, 3.0, 6.0),
    }
    for marker_id, (step, drawn, lo, hi) in expected.items():
        row = rows[marker_id]
        assert (row.test_id, row.step, int(row.drawn)) == ("HAND", step, drawn)
        assert row.mass_lo_kg == pytest.approx(lo) and row.q_lo_m2 == pytest.approx(lo / 500.0)
        if hi is None:
            assert row.mass_hi_kg is None and row.q_hi_m2 is None
        else:
            assert row.mass_hi_kg == pytest.approx(hi) and row.q_hi_m2 == pytest.approx(hi / 500.0)
    assert rows["A"].x0_m == pytest.approx(-0.3) and rows["A"].z0_m == pytest.approx(0.05)
    assert (summary.test_id, summary.n_markers, summary.n_drawn) == ("HAND", 4, 3)
    assert summary.total_mass_kg == pytest.approx(6.0)
    assert (summary.dip_deg, summary.ore_width_m, summary.repetition) == (55.0, pytest.approx(0.4), 1)
    assert summary.content_sha256 == read_test_folder(folder).content_sha256


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutation=MUTATION)
def test_garbled_folders_are_stored_or_refused(sqlite_engine, mutation):
    name, kind, a, b, noise = mutation
    files = {**valid_files(), name: mutate(valid_files()[name], kind, a, b, noise)}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "T"
        folder.mkdir()
        for file_name, data in files.items():
            (folder / file_name).write_bytes(data)
        try:  # the reader alone decides whether the folder is valid
            record, problem = read_test_folder(folder), None
        except RecordError as exc:
            record, problem = None, exc
        outcomes, _, err = ingest(sqlite_engine, folder, replace=True)
    (outcome,) = outcomes
    assert all("\n" not in line for line in err)
    if problem is not None:  # refused in one line saying what the reader said, nothing stored under it
        assert outcome.status == "refused" and str(problem) in outcome.message, (outcome, problem)
        assert outcome.message in err
        return
    assert outcome.status in {"stored", "replaced", "skipped"}, outcome  # skipped: this content stored already
    with sqlite_engine.connect() as c:
        stored = c.execute(text("SELECT content_sha256, (SELECT COUNT(*) FROM marker m WHERE m.test_pk = t.id) "
                                "FROM test t WHERE test_id = :id"), {"id": record.test_id}).one()
    assert stored == (record.content_sha256, record.n_markers)


# --- the real command line, other processes --------------------------------------------


def run_cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"}
    return subprocess.run([str(DRAWLAB_EXE), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_cli_refuses_broken_copies_by_name_and_replaces(db_url, tmp_path):
    good = write_batch(tmp_path / "batch" / "good", 4)
    broken = tmp_path / "batch" / "broken"
    break_copy(good[0], broken / "a", "BROKEN-Z0", "markers.csv", ",50.0,", ",-5.0,")
    break_copy(good[1], broken / "b", "BROKEN-STEP", "draws.csv", "\n3,", "\n4,")
    (break_copy(good[2], broken / "c", "BROKEN-FILE", "draws.csv", "", "") / "draws.csv").unlink()

    done = run_cli("ingest", "batch", "--db", db_url, cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    stderr = done.stderr.strip().splitlines()
    assert len(stderr) == 3, done.stderr
    assert any(l.startswith("refused BROKEN-Z0: markers.csv line 2, field z0: must be above 0") for l in stderr)
    assert any(l.startswith("refused BROKEN-STEP: draws.csv line 5, field step: step 4 appears twice") for l in stderr)
    assert any(l.startswith("refused BROKEN-FILE: draws.csv: file is missing") for l in stderr)
    assert done.stdout.strip().splitlines()[-1] == "4 stored, 0 replaced, 0 skipped, 3 refused"
    engine = make_engine(db_url)
    assert set(counts_by_test(engine)) == {folder.name for folder in good}
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT COUNT(*) FROM refused_input WHERE line IS NOT NULL")) == 2
    assert_sqlite_intact(db_url)

    changed = good[3] / "draws.csv"
    changed.write_text(changed.read_text().replace("\n1,", "\n1,9", 1))
    done = run_cli("ingest", str(good[3]), "--db", db_url, cwd=tmp_path)
    assert done.returncode == 1 and "already stored with other content" in done.stderr
    done = run_cli("ingest", str(good[3]), "--db", db_url, "--replace", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "0 stored, 1 replaced, 0 skipped, 0 refused"
    with engine.connect() as connection:
        assert connection.scalar(text("SELECT stale FROM test WHERE test_id = :t"), {"t": good[3].name})
    engine.dispose()


def test_cli_init_and_ingest_with_default_database(tmp_path):
    write_test_folder(tmp_path / "tests")
    assert run_cli("init", cwd=tmp_path).stdout.strip() == "database at head: sqlite:///drawlab.db"
    done = run_cli("ingest", "tests", cwd=tmp_path)
    assert done.returncode == 0 and "1 stored" in done.stdout
    assert (tmp_path / "drawlab.db").exists()


def test_sigkill_in_the_middle_leaves_no_partial_test(db_url, tmp_path):
    n_tests, n_markers, n_steps = 60, 2000, 40
    write_batch(tmp_path / "big", n_tests, n_markers=n_markers, n_steps=n_steps)
    run_cli("init", "--db", db_url, cwd=tmp_path)
    env = {**{k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"}, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [str(DRAWLAB_EXE), "ingest", "big", "--db", db_url],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        stored_lines = 0
        while stored_lines < 5:
            line = process.stdout.readline()
            assert line, "ingest ended before it could be killed"
            stored_lines += line.startswith("stored")
        time.sleep(0.01)  # most likely inside the next test's transaction now
        process.send_signal(signal.SIGKILL)
        assert process.wait(timeout=30) == -signal.SIGKILL
    finally:
        process.kill()
        process.stdout.close()

    assert_sqlite_intact(db_url)
    engine = make_engine(db_url)
    stored = counts_by_test(engine)
    assert 5 <= len(stored) < n_tests
    assert set(stored.values()) == {(n_markers, n_steps)}  # every stored test is whole
    outcomes, _, _ = ingest(engine, tmp_path / "big")  # a rerun completes the batch
    assert sum(o.status == "skipped" for o in outcomes) == len(stored)
    assert len(counts_by_test(engine)) == n_tests
    engine.dispose()


def test_two_processes_ingesting_at_once(db_url, tmp_path):
    """Both start on an empty database (so they also race to create the schema)."""
    for name in ("one", "two", "shared"):
        write_batch(tmp_path / "tmp" / name, 12, n_markers=300, id_prefix=f"{name}-")
    env = {k: v for k, v in os.environ.items() if k != "DRAWLAB_DB"}
    processes = [
        subprocess.Popen(
            [str(DRAWLAB_EXE), "ingest", f"tmp/{mine}", "tmp/shared", "--db", db_url],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for mine in ("one", "two")
    ]
    results = [(p.wait(timeout=120), *p.communicate()) for p in processes]
    for returncode, stdout, stderr in results:
        assert returncode == 0, stderr
        assert "locked" not in stderr
    summaries = [stdout.strip().splitlines()[-1] for _, stdout, _ in results]
    stored = [int(s.split()[0]) for s in summaries]
    skipped = [int(s.split(", ")[2].split()[0]) for s in summaries]
    assert sum(stored) == 36 and sum(skipped) == 12
    engine = make_engine(db_url)
    assert set(counts_by_test(engine).values()) == {(300, 6)} and len(counts_by_test(engine)) == 36
    engine.dispose()
    assert_sqlite_intact(db_url)



# --- plausibility warnings ------------------------------------------------------------


def warning_rows(engine) -> list[tuple]:
    with engine.connect() as connection:
        query = "SELECT test_id, kind, file, line, field FROM test_warning ORDER BY test_id, kind, line"
        return [tuple(r) for r in connection.execute(text(query))]


def test_warnings_are_stored_with_the_test_printed_and_replaced(engine, tmp_path):
    draws = [(1, 2.0), (2, 2.0), (3, 2000.0), (4, 2.0), (5, 2.0), (6, 2.0)]
    folder = write_test_folder(tmp_path / "a", draws=draws)
    copy = write_test_folder(tmp_path / "b", test_id="D55-W40-R1-copy")  # same scheme, same repetition
    outcomes, out, err = ingest(engine, folder, copy)
    assert [o.status for o in outcomes] == ["stored", "stored"] and not err
    assert "; 1 plausibility warning" in out[0]
    assert out[1].startswith("warning D55-W40-R1: draws.csv line 4, field mass: step 3 weighs 2000 kg")
    assert out[3].startswith("warning D55-W40-R1-copy: test.toml, field repetition: repetition 1 is also that of D55-W40-R1")
    assert warning_rows(engine) == [
        ("D55-W40-R1", "step_mass", "draws.csv", 4, "mass"),
        ("D55-W40-R1-copy", "duplicate_repetition", "test.toml", None, "repetition"),
    ]
    write_test_folder(tmp_path / "a")  # the fixed weighing replaces the warning
    outcomes, out, _ = ingest(engine, folder, replace=True)
    assert outcomes[0].status == "replaced" and not any(line.startswith("warning") for line in out)
    assert warning_rows(engine) == [("D55-W40-R1-copy", "duplicate_repetition", "test.toml", None, "repetition")]
    with engine.connect() as connection:  # the view names the scheme
        assert connection.scalar(text("SELECT scheme FROM test_warning")) == "D55-W40"


def test_a_refused_test_stores_no_warning(engine, tmp_path):
    folder = write_test_folder(tmp_path, draws=[(1, 2.0), (2, 2000.0), (3, 2.0)], markers_text="marker_id,x0,z0,step\nA,1,-5,\n")
    outcomes, _, _ = ingest(engine, folder)
    assert outcomes[0].status == "refused" and warning_rows(engine) == []


def test_dips_equal_to_the_labels_precision_join_one_scheme_with_a_warning(engine, tmp_path):
    # 45 and 45.0000001 share the label D45-W40: before, the second test's new scheme
    # collided with the first on the label's unique key and the whole batch aborted
    first = write_test_folder(tmp_path / "a", test_id="D45-W40-R1", dip_deg=45.0)
    second = write_test_folder(tmp_path / "b", test_id="D45-W40-R2", dip_deg=45.0000001, repetition=2)
    other = write_test_folder(tmp_path / "c", test_id="D45.5-W40-R1", dip_deg=45.5)
    outcomes, out, err = ingest(engine, first, second, other)
    assert [o.status for o in outcomes] == ["stored", "stored", "stored"] and not err
    with engine.connect() as connection:
        schemes = connection.execute(text("SELECT label, dip_deg FROM scheme ORDER BY label")).all()
        joined = connection.execute(text("SELECT t.test_id, s.label FROM test t JOIN scheme s ON s.id = t.scheme_id "
                                          "ORDER BY t.test_id")).all()
    assert [tuple(r) for r in schemes] == [("D45-W40", 45.0), ("D45.5-W40", 45.5)]
    assert [tuple(r) for r in joined] == [("D45-W40-R1", "D45-W40"), ("D45-W40-R2", "D45-W40"),
                                          ("D45.5-W40-R1", "D45.5-W40")]
    assert warning_rows(engine) == [("D45-W40-R2", "scheme_joined", "test.toml", None, "dip_deg")]
    assert any("join scheme D45-W40, stored as dip 45.0 deg" in line for line in out)


def test_the_walls_of_a_test_are_stored_in_metres(engine, tmp_path):
    folder = write_test_folder(tmp_path, "WALLS", length_unit="mm", footwall_x0=20.0, hanging_wall_x0=-225.0)
    ingest_paths(engine, [folder], echo=lambda _m: None, echo_err=lambda _m: None)
    with engine.connect() as c:
        assert c.execute(text("SELECT footwall_x0_m, hanging_wall_x0_m FROM test")).one() == (0.02, -0.225)


SAMPLE_DATA = Path(__file__).parents[1] / "sample_data"


def sample_copy(target: Path, source: str, test_id: str, **toml_changes: str) -> Path:
    """A copy of a sample test under ``test_id``, with test.toml lines ``key = value`` replaced."""
    folder = shutil.copytree(SAMPLE_DATA / source, target / test_id)
    toml = folder / "test.toml"
    lines = toml.read_text().replace(f'test_id = "{source}"', f'test_id = "{test_id}"').splitlines()
    toml.write_text("\n".join(next((f"{k} = {v}" for k, v in toml_changes.items() if line.startswith(f"{k} =")),
                                   line) for line in lines) + "\n")
    return folder


def test_a_whole_test_in_the_wrong_unit_is_warned_against_the_stored_tests(engine, tmp_path):
    """Grams declared on kilograms: 1/1000 of its scheme's other tests; centimetres declared on
    millimetres: markers 10 times as high as the tests of its dip, in a scheme of its own."""
    grams = sample_copy(tmp_path, "D55-W40-R3", "D55-W40-R3", mass_unit='"g"')
    centimetres = sample_copy(tmp_path, "D55-W40-R3", "D55-W400-R1", length_unit='"cm"', repetition="1")
    outcomes, out, err = ingest(engine, SAMPLE_DATA / "D55-W40-R1", SAMPLE_DATA / "D55-W40-R2", grams, centimetres)
    assert [o.status for o in outcomes] == ["stored"] * 4 and not err
    assert outcomes[2].warnings == (
        "warning D55-W40-R3: test.toml, field mass_unit: total mass 0.158 kg is 1/1000 of its scheme's other "
        "tests (158 kg): mass_unit 'g' where 'kg' was meant?",)
    assert outcomes[3].warnings == (
        "warning D55-W400-R1: test.toml, field length_unit: markers reach 6 m above the drawpoint, 10 times the "
        "tests of dip 55 in scheme D55-W40 (0.6 m), and the test is alone in scheme D55-W400: length_unit 'cm' "
        "where 'mm' was meant?",)
    assert warning_rows(engine) == [("D55-W40-R3", "unit_slip", "test.toml", None, "mass_unit"),
                                    ("D55-W400-R1", "unit_slip", "test.toml", None, "length_unit")]


def test_the_sample_data_stored_together_raise_no_unit_slip(engine):
    outcomes, out, _ = ingest(engine, SAMPLE_DATA)
    assert len(outcomes) == 18 and not any(o.warnings for o in outcomes)
