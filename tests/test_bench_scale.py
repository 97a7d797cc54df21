"""drawlab bench --case scale: the archive it simulates, what it measures of a child process,
its verdicts, and one tiny size end to end (real drawlab runs, a real temporary Prefect
server; no timing asserted)."""

import json
import os
import sys
import time

import pytest

from pipeline.bench import CASES, DEFAULT_CASES
from pipeline.bench import scale as bs
from pipeline.bench.main import main
from tests.test_cli_errors import assert_one_line_error, run_cli


def test_sizes_parse_and_a_bad_one_is_named():
    assert bs.parse_sizes("30,100") == (30, 100)
    with pytest.raises(ValueError, match="'x'"):
        bs.parse_sizes("30,x")
    with pytest.raises(ValueError, match="'0'"):
        bs.parse_sizes("0")


def test_a_bad_scale_size_is_one_line_and_exit_2(tmp_path):
    done = run_cli("bench", "--case", "scale", "--scale-sizes", "3,-1", cwd=tmp_path)
    assert_one_line_error(done, "--scale-sizes: '-1' is not a whole number of schemes")
    assert not (tmp_path / "out").exists()  # nothing ran


def test_the_scale_case_runs_only_when_asked():
    assert "scale" in CASES and "scale" not in DEFAULT_CASES


def test_the_chosen_sizes_come_from_the_argument_the_environment_or_the_defaults(monkeypatch):
    monkeypatch.delenv(bs.SIZES_ENV, raising=False)
    assert bs.chosen_sizes(False) == (30, 100) and bs.chosen_sizes(True) == (6, 12)
    monkeypatch.setenv(bs.SIZES_ENV, "4,8")
    assert bs.chosen_sizes(False) == (4, 8)
    assert bs.chosen_sizes(True, (2,)) == (2,)


def test_a_hundred_schemes_have_distinct_dips_and_widths():
    specs = bs.scale_schemes(100)
    assert len({(s.dip_deg, s.ore_width_mm) for s in specs}) == 100
    assert len({s.scheme_code() for s in specs}) == 100
    assert all(s.params.dip_deg == s.dip_deg for s in specs)


def test_the_archive_holds_three_tests_of_828_markers_per_scheme_and_one_change_rewrites_one(tmp_path):
    specs = bs.write_archive(tmp_path, 2)
    folders = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert [p.name for p in folders] == ["D45-W16-R1", "D45-W16-R2", "D45-W16-R3",
                                         "D46-W16-R1", "D46-W16-R2", "D46-W16-R3"]
    lines = (folders[0] / "markers.csv").read_text().splitlines()
    assert len(lines) - 1 == 828  # header
    before = {p.name: (p / "markers.csv").read_bytes() for p in folders}
    assert bs.change_one_test(tmp_path, specs[0]) == "D45-W16-R1"
    after = {p.name: (p / "markers.csv").read_bytes() for p in folders}
    assert [name for name in before if before[name] != after[name]] == ["D45-W16-R1"]


def test_peak_memory_is_the_childs_own_and_lines_are_stamped(tmp_path):
    code = "import sys; b = bytearray(300 * 2**20); b[::4096] = b'x' * len(b[::4096]); print('done'); sys.exit(3)"
    done = bs.run_measured([sys.executable, "-c", code], {}, tmp_path)
    assert done.exit_code == 3
    assert done.max_rss_kib >= 300 * 1024
    assert 0.0 < done.cpu_s
    assert [line for _, line in done.lines] == ["done"]
    assert 0.0 <= done.lines[0][0] <= done.wall_s


def test_the_ingest_phase_runs_from_the_runs_start_to_the_last_ingest_line():
    done = bs.Finished(10.0, 1, 0, [(1.0, "prefect: temporary"), (5.0, "  ingest  [1/2] A ran"),
                                    (6.5, "  ingest  [2/2] B ran"), (8.0, "  fit     [1/1] S ran")],
                       started_epoch=1000.0)
    assert bs.ingest_phase_s(done, run_started_epoch=1004.0) == pytest.approx(2.5)
    assert bs.ingest_phase_s(bs.Finished(1.0, 1, 0, [(0.5, "no flow")]), 1000.0) is None


def _run_row(method, **extra):
    return {**dict(case="scale", method=method, server="temporary", schemes=3, seconds=10.0, compute_s=4.0,
                   ingest_phase_s=3.0, figures_drawn=9, figures_total=9, figures_changed=[], steps_failed=0), **extra}


def test_a_one_change_run_that_redraws_another_schemes_figure_misses_its_target():
    labels = ["D45-W16", "D46-W16", "D47-W16"]
    rows = [dict(case="scale", method="drawlab ingest", server="-", schemes=3, seconds=2.0), _run_row("cold"),
            _run_row("one change", figures_drawn=4, changed_scheme="D45-W16",
                     figures_changed=["iez_D45-W16.png", "overview.png", "residuals_D46-W16.png"])]
    bs.judge(rows, labels)
    cold, change = rows[1], rows[2]
    assert cold["wall_per_compute"] == 2.5 and not cold["target_wall_met"]
    assert cold["ingest_ratio"] == 1.5 and cold["target_ingest_met"]
    assert change["figures_foreign"] == ["residuals_D46-W16.png"] and not change["target_figures_met"]
    change["figures_changed"] = ["iez_D45-W16.png", "overview.png"]
    cold["seconds"], cold["steps_failed"] = 7.0, 1
    bs.judge(rows, labels)
    assert change["figures_foreign"] == [] and change["target_figures_met"]
    assert cold["wall_per_compute"] == 1.75 and not cold["target_wall_met"]  # a failed step: not met
    cold["steps_failed"] = 0
    bs.judge(rows, labels)
    assert cold["target_wall_met"]
    cold["seconds"] = 3.0  # summed steps above the wall: they overlapped and waited, no verdict
    bs.judge(rows, labels)
    assert cold["target_wall_met"] is None


def test_compute_sums_the_last_runs_steps_that_ran_and_keeps_failed_ones_apart(tmp_path):
    from pipeline.store.db import make_engine, session_factory, upgrade_to_head
    from pipeline.store.runlog import StepOutcome, record_step, start_run

    engine = make_engine(f"sqlite:///{tmp_path / 'runs.db'}")
    upgrade_to_head(engine)
    with session_factory(engine).begin() as session:
        old = start_run(session, "v")
        record_step(session, old, StepOutcome("fit", "A", "ran", "ok", 100.0))
        run = start_run(session, "v")
        for step, subject, status, seconds, reason in [
                ("ingest", "A-R1", "ran", 0.5, "stored"), ("fit", "A", "ran", 2.0, "ok"),
                ("fit", "B", "failed", 31.0, "OperationalError: database is locked\n[SQL: BEGIN]"),
                ("contour", "B", "failed", 0.0, "OperationalError: database is locked\n[SQL: BEGIN]"),
                ("grid", "A", "skipped", 0.0, "unchanged"), ("report", "all", "ran", 1.5, "wrote")]:
            record_step(session, run, StepOutcome(step, subject, status, reason, seconds))
    engine.dispose()
    got = bs.run_compute(tmp_path / "runs.db")
    assert got["run_id"] == run
    assert abs(got["run_started_epoch"] - time.time()) < 600  # stored in UTC, read back as UTC
    assert got["steps_s"] == {"ingest": 0.5, "fit": 2.0, "contour": 0.0, "grid": 0.0, "report": 1.5}
    assert got["compute_s"] == 4.0 and got["steps_ran"] == 3
    assert got["ran_by_step"] == {"ingest": 1, "fit": 1, "report": 1}
    assert got["steps_failed"] == 2 and got["failed_s"] == 31.0
    assert got["failed_reasons"] == {"fit: OperationalError: database is locked": 1,
                                     "contour: OperationalError: database is locked": 1}


def test_two_schemes_end_to_end_rows_plot_and_fewer_figures_after_one_change(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(bs.SERVERS_ENV, "warm")  # started once: cheaper than two temporary servers
    out = tmp_path / "bench"
    assert main(json_path=tmp_path / "rows.json", out=out, cases=("scale",), scale_sizes=(2,)) == 0
    rows = json.loads((tmp_path / "rows.json").read_text())
    assert [(r["method"], r["server"]) for r in rows] == [("drawlab ingest", "-"), ("cold", "warm"),
                                                          ("one change", "warm")]
    fields = {"case", "method", "n_points", "seconds", "schemes", "tests", "markers", "peak_rss_mb", "exit_code"}
    assert all(fields <= set(r) and r["schemes"] == 2 and r["tests"] == 6 and r["markers"] == 6 * 828
               and r["exit_code"] == 0 and r["peak_rss_mb"] > 0 for r in rows)
    ingest, cold, change = rows
    for r in (cold, change):
        assert r["steps_failed"] == 0, r["failed_reasons"]
        assert set(r["steps_s"]) == {"ingest", "fit", "contour", "grid", "report"}
        assert r["compute_s"] == pytest.approx(sum(r["steps_s"].values()))
        # the two schemes' steps run at once (a thread each): summed, they may exceed the wall,
        # never the wall times the threads
        assert 0.0 < r["compute_s"] <= r["seconds"] * max(2, os.cpu_count() or 2)
        assert 0.0 < r["cpu_s"]
        assert r["overhead_s"] == pytest.approx(r["seconds"] - r["compute_s"])
        assert 0.0 < r["ingest_phase_s"] < r["seconds"]
    assert cold["figures_drawn"] == cold["figures_total"] > 0
    assert 0 < change["figures_drawn"] < cold["figures_drawn"]
    assert change["changed_test"] == "D45-W16-R1" and change["changed_scheme"] == "D45-W16"
    assert "iez_D45-W16.png" in change["figures_changed"]
    assert not any("D46-W16" in name for name in change["figures_changed"])
    assert change["target_figures_met"] and change["steps_ran"] < cold["steps_ran"]
    assert change["ran_by_step"]["ingest"] == 1 and change["ran_by_step"]["fit"] == 1
    overlapped = cold["compute_s"] > cold["seconds"]  # then the wall's ratio says nothing (no verdict)
    assert (cold["target_wall_met"] is None) if overlapped else isinstance(cold["target_wall_met"], bool)
    assert isinstance(cold["target_ingest_met"], bool)
    assert (out / "bench_scale.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "== scale" in printed and "one change (2 schemes, warm server" in printed
