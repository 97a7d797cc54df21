"""The plan of ``drawlab run``: steps planned from content keys, an empty plan run without Prefect."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("PREFECT_HOME", tempfile.mkdtemp(prefix="drawlab-prefect-"))
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")

import pytest  # noqa: E402
from sqlalchemy import text  # noqa: E402
from sqlalchemy.orm import Session  # noqa: E402

from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes  # noqa: E402
from pipeline.run.plan import make_plan, make_plan_with, read_verified  # noqa: E402
from pipeline.store.db import make_engine  # noqa: E402

SCHEMES = [table1_schemes()[1], table1_schemes()[4]]  # 55/32 and 50/40
HEAVY = ("prefect", "matplotlib", "xarray", "netCDF4", "pandas", "scipy", "alembic")


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A batch after one complete run (grids and report), through the real flow."""
    from prefect.testing.utilities import prefect_test_harness

    from tests.conftest import PREFECT_STARTUP_TIMEOUT_S

    from pipeline.run import flows

    root = tmp_path_factory.mktemp("plan") / "work"  # the report names the database: each test works here
    simulate_batch(root / "batch", SCHEMES, repetitions=2, seed=9)
    url = f"sqlite:///{root / 'run.db'}"
    with prefect_test_harness(server_startup_timeout=PREFECT_STARTUP_TIMEOUT_S):
        result = flows.drawlab_run(data=str(root / "batch"), db_url=url, out=str(root / "out"))
    flows.close_engines()
    assert result["status"] == "completed"
    shutil.copytree(root, root.with_name("pristine"))
    return root


@pytest.fixture
def state(done):
    """The finished run as it was, at its own path (copies keep mtimes, so its files stay checked)."""
    shutil.rmtree(done)
    shutil.copytree(done.with_name("pristine"), done)
    return done


def url_of(root: Path) -> str:
    return f"sqlite:///{root / 'run.db'}"


def drawlab(root: Path, *args: str, probe: bool = False,
            modules: tuple[str, ...] = HEAVY) -> subprocess.CompletedProcess:
    """``drawlab run ARGS`` in a fresh interpreter; with ``probe`` it prints, last, which of
    ``modules`` (the heavy libraries) it imported."""
    script = ("import sys\nfrom pipeline.cli import app\ntry:\n    app(sys.argv[1:])\nexcept SystemExit as e:\n"
              "    code = e.code\nprint('IMPORTED', [m for m in %r if m in sys.modules])\nsys.exit(code)\n"
              % (modules,))
    command = [sys.executable, "-c", script] if probe else [str(Path(sys.executable).with_name("drawlab"))]
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    return subprocess.run([*command, "run", "--db", url_of(root), "--data", str(root / "batch"), "--out",
                           str(root / "out"), *args], capture_output=True, text=True, env=env, cwd=root, timeout=600)


def imported(proc: subprocess.CompletedProcess) -> list[str]:
    line = [x for x in proc.stdout.splitlines() if x.startswith("IMPORTED")][-1]
    return eval(line.removeprefix("IMPORTED "))


def files_under(folder: Path) -> dict[str, tuple[int, int, str]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns,
                                         hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_without_a_database_every_test_and_the_report_are_planned(tmp_path):
    simulate_batch(tmp_path / "batch", SCHEMES, repetitions=2, seed=9)
    plan = make_plan(f"sqlite:///{tmp_path / 'none.db'}", tmp_path / "batch", tmp_path / "out")
    assert [(s.step, s.reason) for s in plan.todo] == [("ingest", "new test")] * 4 + [
        ("report", "after the steps above")]
    assert not (tmp_path / "none.db").exists() and not (tmp_path / "out").exists()


def test_plan_flag_prints_the_plan_and_changes_nothing(state):
    before_db, before_out = (state / "run.db").read_bytes(), files_under(state / "out")
    proc = drawlab(state, "--plan", probe=True, modules=HEAVY + ("sqlalchemy", "numpy"))  # sqlite3 alone
    assert proc.returncode == 0, proc.stderr
    assert "plan: 0 steps to run: nothing changed" in proc.stdout
    assert "skip  ingest  x4: already stored with identical content" in proc.stdout
    assert "skip  grid    x2: fit parameters and scene unchanged" in proc.stdout
    assert imported(proc) == []
    assert (state / "run.db").read_bytes() == before_db and files_under(state / "out") == before_out
    assert sorted(p.name for p in state.iterdir()) == ["batch", "out", "run.db"]  # no -wal, no -shm left


def test_an_unchanged_run_is_recorded_without_prefect_and_leaves_the_report_alone(state):
    report = state / "out" / "report" / "report.html"
    before = (report.read_bytes(), report.stat().st_mtime_ns)
    proc = drawlab(state, probe=True)
    assert proc.returncode == 0, proc.stderr
    assert "prefect: not started (nothing changed)" in proc.stdout
    assert "ingest  4 skipped" in proc.stdout and "skipped x2: inputs and code unchanged" in proc.stdout
    assert imported(proc) == []  # not even Alembic: the schema is at head
    assert (report.read_bytes(), report.stat().st_mtime_ns) == before
    engine = make_engine(url_of(state))
    with engine.connect() as c:
        run_id, status, out_dir = c.execute(text("SELECT run_id, status, out_dir FROM pipeline_run "
                                                 "ORDER BY run_id DESC")).first()
        steps = c.execute(text("SELECT step, status, reason FROM run_step WHERE run_id = :r"), {"r": run_id}).all()
    engine.dispose()
    assert status == "completed" and run_id == 2 and out_dir == str(state / "out")
    assert {s for _, s, _ in steps} == {"skipped"} and len(steps) == 4 + 2 * 3 + 1
    assert ("report", "skipped", "results, inputs and report code unchanged") in steps
    last_run = (state / "out" / "report" / "last_run.txt").read_text()
    assert last_run.startswith("drawlab run 2: completed") and "skipped D50-W40: inputs and code unchanged" in last_run


def drawlab_command(root: Path, *args: str) -> subprocess.CompletedProcess:
    """``drawlab ARGS --db ... --out ...`` on the finished run's database and output folder."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    return subprocess.run([str(Path(sys.executable).with_name("drawlab")), *args, "--db", url_of(root), "--out",
                           str(root / "out")], capture_output=True, text=True, env=env, cwd=root, timeout=600)


def test_after_drawlab_report_or_forecast_the_next_run_has_nothing_to_do(state):
    report = state / "out" / "report" / "report.md"
    done = drawlab_command(state, "report")
    assert done.returncode == 0, done.stderr
    assert make_plan(url_of(state), state / "batch", state / "out").empty  # the report just written is checked
    assert "forecast" not in report.read_text().lower()
    other = state.with_name("other")  # another database beside the same output folder: its report is not ours
    other.mkdir(exist_ok=True)
    shutil.copy(state / "run.db", other / "run.db")
    before = report.stat().st_mtime_ns
    done = subprocess.run([str(Path(sys.executable).with_name("drawlab")), "forecast", "--scheme", "D50-W40",
                           "--draws", "30", "--samples", "0", "--db", url_of(other), "--out", str(state / "out")],
                          capture_output=True, text=True, cwd=state, timeout=600)
    assert done.returncode == 0 and "report" not in done.stdout and report.stat().st_mtime_ns == before, done.stdout
    done = drawlab_command(state, "forecast", "--scheme", "D50-W40", "--draws", "30", "--samples", "0")
    assert done.returncode == 0, done.stderr
    assert "report renewed: wrote" in done.stdout  # the report shows forecasts: it is renewed, not left stale
    assert "D50-W40" in report.read_text() and "forecast" in report.read_text().lower()
    plan = make_plan(url_of(state), state / "batch", state / "out")
    assert plan.empty, plan.describe()
    proc = drawlab(state)
    assert proc.returncode == 0 and "prefect: not started (nothing changed)" in proc.stdout, proc.stdout + proc.stderr


def test_after_drawlab_design_or_stope_the_next_run_has_nothing_to_do(state):
    """Both store rows the report shows (design predictions, stopes): an up-to-date report is
    renewed, so the plan stays settled."""
    from tests.stope.layouts import mine_layout

    assert drawlab_command(state, "report").returncode == 0
    done = drawlab_command(state, "design", "--scheme", "D50-W40")
    assert done.returncode == 0 and "report renewed" in done.stdout, done.stdout + done.stderr
    plan = make_plan(url_of(state), state / "batch", state / "out")
    assert plan.empty, plan.describe()
    layout = state / "mine.toml"
    layout.write_text(mine_layout(count=2, resolution=16))
    done = drawlab_command(state, "stope", "--scheme", "D50-W40", "--layout", str(layout), "--samples", "0")
    assert done.returncode == 0 and "report renewed" in done.stdout, done.stdout + done.stderr
    plan = make_plan(url_of(state), state / "batch", state / "out")
    assert plan.empty, plan.describe()


def test_a_changed_test_plans_its_ingest_then_only_its_scheme(state):
    toml = state / "batch" / "D50-W40-R1" / "test.toml"
    toml.write_text(toml.read_text().replace('operator = "drawlab simulate"', 'operator = "someone else"'))
    plan = make_plan(url_of(state), state / "batch", state / "out")
    assert [(s.step, s.subject, s.reason) for s in plan.todo] == [
        ("ingest", "D50-W40-R1", "content changed"), ("report", "all", "after the steps above")]
    from pipeline.store.ingest import ingest_paths

    engine = make_engine(url_of(state))
    ingest_paths(engine, [toml.parent], replace=True, echo=lambda m: None)
    with Session(engine) as session:
        after = make_plan_with(session, None, state / "out", "db")
    engine.dispose()
    assert [(s.step, s.subject) for s in after.todo] == [("fit", "D50-W40"), ("grid", "D50-W40"), ("report", "all")]
    assert {(s.step, s.subject) for s in after.skipped} == {("fit", "D55-W32"), ("contour", "D55-W32"),
                                                            ("grid", "D55-W32")}


def test_a_grid_file_removed_or_replaced_is_planned_again(state):
    grids = sorted((state / "out" / "grids").glob("*.nc"))
    grids[0].unlink()
    os.utime(grids[1], ns=(0, 0))  # not the file that was checked
    plan = make_plan(url_of(state), state / "batch", state / "out")
    assert [(s.step, s.reason) for s in plan.todo] == [
        ("grid", "not checked since its fit, tests or code changed"), ("grid", "no grid file yet"),
        ("report", "after the steps above")]


def test_force_plans_every_scheme(state):
    plan = make_plan(url_of(state), state / "batch", state / "out", force=True)
    assert [(s.step, s.reason) for s in plan.planned("fit")] == [("fit", "--force")] * 2


def test_the_laws_compared_are_part_of_a_schemes_inputs(state):
    plan = make_plan(url_of(state), state / "batch", state / "out", laws=("two_zone", "one_zone"))
    assert [(s.step, s.reason) for s in plan.planned("fit")] == [("fit", "tests, fit unit, laws or code changed")] * 2
    proc = drawlab(state, "--models", "one_zone,two_zone", "--plan", probe=True)
    assert proc.returncode == 0 and proc.stdout.count("run   fit") == 2, proc.stdout + proc.stderr
    assert "scipy" not in imported(proc)  # the law names come without the laws
    proc = drawlab(state, "--models", "kinematic,ellipse,one_zone,two_zone", "--plan")  # every law: the default
    assert "nothing changed" in proc.stdout, proc.stdout


def test_the_flow_runs_only_the_planned_steps(state):
    """A removed grid: one grid task; the other steps recorded skipped with the plan's reasons."""
    from prefect.testing.utilities import prefect_test_harness

    from pipeline.run import flows
    from tests.conftest import PREFECT_STARTUP_TIMEOUT_S

    (state / "out" / "grids" / "drawlab_grid_dip50_width0.40m.nc").unlink()
    plan = make_plan(url_of(state), state / "batch", state / "out")
    with prefect_test_harness(server_startup_timeout=PREFECT_STARTUP_TIMEOUT_S):
        result = flows.drawlab_run(data=str(state / "batch"), db_url=url_of(state), out=str(state / "out"),
                                   plan=plan.to_dict())
    flows.close_engines()
    ran = [(s.step, s.subject) for s in result["steps"] if s.status == "ran"]
    assert ran == [("grid", "D50-W40")]
    report = [s for s in result["steps"] if s.step == "report"]
    assert [(s.status, s.reason) for s in report] == [("skipped", "results, inputs and report code unchanged")]
    assert "grid:drawlab_grid_dip50_width0.40m.nc" in read_verified(state / "out")
    assert make_plan(url_of(state), state / "batch", state / "out").empty  # checked: the next run has nothing


def test_the_plan_computes_the_keys_as_the_steps_do(state):
    from pipeline.analysis.scheme import inputs_sha256
    from pipeline.core.names import default_grid_name
    from pipeline.core.names import scheme_label as plan_label
    from pipeline.core.provenance import scheme_inputs_sha256
    from pipeline.store.analysis import scheme_tests
    from pipeline.store.grids import grid_path

    engine = make_engine(url_of(state))
    with Session(engine) as session:
        for sid, dip, width, label in session.execute(text("SELECT id, dip_deg, ore_width_m, label FROM scheme")).all():
            tests = scheme_tests(session, sid)
            assert scheme_inputs_sha256([t.content_sha256 for t in tests], "mm") == inputs_sha256(tests, "mm")
            assert default_grid_name(dip, width) == grid_path("out", dip, width).name
            assert plan_label(dip, width) == label
    engine.dispose()
    assert json.loads((state / "out" / ".drawlab_verified.json").read_text())["report"]


def test_the_schema_check_without_alembic_agrees_with_alembic(state, tmp_path):
    from pipeline.run.plan import at_head_without_alembic
    from pipeline.store.db import downgrade_to, upgrade_to_head

    engine = make_engine(url_of(state))
    assert at_head_without_alembic(engine)
    engine.dispose()
    fresh = make_engine(f"sqlite:///{tmp_path / 'fresh.db'}")
    assert not at_head_without_alembic(fresh)
    upgrade_to_head(fresh)
    assert at_head_without_alembic(fresh)
    downgrade_to(fresh, "0002")
    assert not at_head_without_alembic(fresh)
    fresh.dispose()


@pytest.mark.parametrize("encoding", ["utf-8-sig", "utf-16"])
def test_a_test_toml_saved_with_a_bom_has_the_key_ingest_gives_it(tmp_path, encoding):
    from pipeline.labfiles.reader import read_test_folder
    from pipeline.run.plan import folder_key
    from tests.labfiles import write_test_folder

    folder = write_test_folder(tmp_path / "plain")
    text_ = (folder / "test.toml").read_text(encoding="utf-8")
    (folder / "test.toml").write_bytes(text_.encode(encoding))  # as Excel or Notepad save it
    record = read_test_folder(folder)
    assert folder_key(folder) == (record.test_id, record.content_sha256) and record.test_id == "D55-W40-R1"


# --- the plan through sqlite3 and through SQLAlchemy ------------------------------------------


def plan_both_ways(url: str, data: Path | None, out: Path, **options):
    """The plan through sqlite3 and through SQLAlchemy, each opened as ``--plan`` opens the
    database (untouched) and as a run does: required to be one and the same ``Plan``."""
    plans = [make_plan(url, data, out, untouched=untouched, sqlalchemy=via, **options)
             for via in (False, True) for untouched in (True, False)]
    assert all(p == plans[0] for p in plans[1:]), [p.describe() for p in plans]
    return plans[0]


def todo_of(plan) -> list[tuple[str, str, str]]:
    return [(s.step, s.subject, s.reason) for s in plan.todo]


def test_no_database_file_or_an_empty_one_plans_alike_both_ways(tmp_path):
    import sqlite3

    from pipeline.store.db import upgrade_to_head

    simulate_batch(tmp_path / "batch", SCHEMES, repetitions=2, seed=9)
    everything = [("ingest", "new test")] * 4 + [("report", "after the steps above")]
    plan = plan_both_ways(f"sqlite:///{tmp_path / 'none.db'}", tmp_path / "batch", tmp_path / "out")
    assert [(s.step, s.reason) for s in plan.todo] == everything and not (tmp_path / "none.db").exists()
    sqlite3.connect(tmp_path / "bare.db").execute("CREATE TABLE other (x)").connection.commit()  # no drawlab table
    plan = plan_both_ways(f"sqlite:///{tmp_path / 'bare.db'}", tmp_path / "batch", tmp_path / "out")
    assert [(s.step, s.reason) for s in plan.todo] == everything
    engine = make_engine(f"sqlite:///{tmp_path / 'head.db'}")
    upgrade_to_head(engine)  # every table, no row
    engine.dispose()
    plan = plan_both_ways(f"sqlite:///{tmp_path / 'head.db'}", tmp_path / "batch", tmp_path / "out")
    assert [(s.step, s.reason) for s in plan.todo] == everything
    plan = plan_both_ways(f"sqlite:///{tmp_path / 'head.db'}", None, tmp_path / "out")  # no test stored
    assert todo_of(plan) == [("report", "all", "not checked since its inputs changed")]


def test_after_a_run_both_ways_plan_nothing_and_compute_the_same_keys(state):
    from pipeline.run.plan import grid_verify_key, report_verify_key
    from pipeline.store.readonly import SqliteReader

    for options in ({}, {"force": True}, {"laws": ("two_zone", "one_zone")}, {"grids": False, "report": False}):
        plan = plan_both_ways(url_of(state), state / "batch", state / "out", **options)
        assert plan.empty == (not options.get("force") and "laws" not in options), options
    assert len(plan_both_ways(url_of(state), None, state / "out").skipped) == 2 * 3 + 1
    engine = make_engine(url_of(state))
    grid = state / "out" / "grids" / "drawlab_grid_dip50_width0.40m.nc"
    with Session(engine) as session, SqliteReader(state / "run.db", untouched=True) as reader:
        sid = session.execute(text("SELECT id FROM scheme WHERE dip_deg = 50")).scalar_one()
        assert grid_verify_key(reader, sid, grid) == grid_verify_key(session, sid, grid)
        assert report_verify_key(reader, state / "out", "db") == report_verify_key(session, state / "out", "db")
    engine.dispose()


def test_a_refusal_superseded_by_an_ingest_that_stores_nothing_changes_the_reports_key(state):
    """The report lists current refusals: a folder refused, then put back as stored (its
    ingest skips it and marks the refusal superseded, inserting no row), is a new report."""
    from pipeline.run.plan import report_verify_key
    from pipeline.store.ingest import ingest_paths
    from pipeline.store.readonly import SqliteReader

    markers = state / "batch" / "D50-W40-R1" / "markers.csv"
    good = markers.read_text()
    engine = make_engine(url_of(state))
    quiet = lambda _: None  # noqa: E731
    markers.write_text(good.replace("\n", "\nbroken,1,seven,\n", 1))
    ingest_paths(engine, [markers.parent], echo=quiet, echo_err=quiet)

    def keys() -> tuple[str, str]:
        with Session(engine) as session, SqliteReader(state / "run.db", untouched=True) as reader:
            return report_verify_key(session, state / "out", "db"), report_verify_key(reader, state / "out", "db")

    refused = keys()
    markers.write_text(good)
    ingest_paths(engine, [markers.parent], echo=quiet, echo_err=quiet)
    with engine.connect() as c:
        assert c.execute(text("SELECT COUNT(*) FROM refused_input WHERE superseded_at IS NOT NULL")).scalar() == 1
    superseded = keys()
    engine.dispose()
    assert refused[0] == refused[1] and superseded[0] == superseded[1]  # both ways alike
    assert superseded[0] != refused[0]


def test_a_changed_test_plans_alike_both_ways_before_and_after_its_ingest(state):
    toml = state / "batch" / "D50-W40-R1" / "test.toml"
    toml.write_text(toml.read_text().replace('operator = "drawlab simulate"', 'operator = "someone else"'))
    plan = plan_both_ways(url_of(state), state / "batch", state / "out")
    assert todo_of(plan) == [("ingest", "D50-W40-R1", "content changed"), ("report", "all", "after the steps above")]
    from pipeline.store.ingest import ingest_paths

    engine = make_engine(url_of(state))
    ingest_paths(engine, [toml.parent], replace=True, echo=lambda m: None)
    with engine.connect():  # a writer still open: its write-ahead log lies beside the file
        assert Path(f"{state / 'run.db'}-wal").exists()
        for data in (None, state / "batch"):
            plan = plan_both_ways(url_of(state), data, state / "out")
            assert [(s.step, s.subject) for s in plan.todo] == [("fit", "D50-W40"), ("grid", "D50-W40"),
                                                                ("report", "all")]
    engine.dispose()


def test_a_changed_grid_or_report_file_plans_alike_both_ways(state):
    grids = sorted((state / "out" / "grids").glob("*.nc"))
    os.utime(grids[0], ns=(0, 0))
    plan = plan_both_ways(url_of(state), state / "batch", state / "out")
    assert [(s.step, s.reason) for s in plan.todo] == [
        ("grid", "not checked since its fit, tests or code changed"), ("report", "after the steps above")]
    grids[0].unlink()
    plan = plan_both_ways(url_of(state), state / "batch", state / "out")
    assert [(s.step, s.reason) for s in plan.todo] == [("grid", "no grid file yet"),
                                                       ("report", "after the steps above")]
    shutil.rmtree(state)
    shutil.copytree(state.with_name("pristine"), state)
    report = state / "out" / "report" / "report.html"
    report.write_text(report.read_text() + "\n")
    plan = plan_both_ways(url_of(state), state / "batch", state / "out")
    assert todo_of(plan) == [("report", "all", "not checked since its inputs changed")]


def test_postgresql_plans_through_sqlalchemy_as_sqlite_does(db_url, tmp_path):
    """The same ingested tests on either database: the same plan (PostgreSQL: the SQLAlchemy route)."""
    from pipeline.run.plan import grid_verify_key, remember_verified, report_verify_key
    from pipeline.store.db import upgrade_to_head
    from pipeline.store.ingest import ingest_paths
    from pipeline.store.runlog import StepOutcome

    simulate_batch(tmp_path / "batch", SCHEMES, repetitions=1, seed=9)
    engine = make_engine(db_url)
    upgrade_to_head(engine)
    ingest_paths(engine, [tmp_path / "batch"], echo=lambda m: None)
    engine.dispose()
    plan = make_plan(db_url, tmp_path / "batch", tmp_path / "out", untouched=True)
    assert [(s.step, s.reason) for s in plan.skipped] == [("ingest", "already stored with identical content")] * 2
    assert [(s.step, s.reason) for s in plan.todo] == [("fit", "not analysed yet"), ("grid", "after its fit")] * 2 + [
        ("report", "after the steps above")]
    if db_url.startswith("sqlite"):
        assert plan_both_ways(db_url, tmp_path / "batch", tmp_path / "out") == plan
    engine = make_engine(db_url)
    with Session(engine) as session:  # the keys a run records, through a session on either database
        remember_verified(session, tmp_path / "out", "db", [StepOutcome("report", "all", "ran", None, 0.0)])
        assert read_verified(tmp_path / "out") == {"report": report_verify_key(session, tmp_path / "out", "db")}
        sid = session.execute(text("SELECT MIN(id) FROM scheme")).scalar_one()
        assert len(grid_verify_key(session, sid, tmp_path / "none.nc")) == 64
    engine.dispose()
