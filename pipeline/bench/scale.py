"""The ``scale`` case of ``drawlab bench``: the pipeline on archives of N simulated schemes.

For each size N (default 30 and 100 schemes; ``--quick`` 6 and 12; ``--scale-sizes`` or
``DRAWLAB_BENCH_SCALE_SIZES`` choose others) an archive of N schemes x 3 repetitions of 828
markers a test is simulated once (seeded, distinct dip and ore width per scheme) into a
temporary folder. Then, in fresh processes as a user would run them: a ``drawlab ingest``
of the archive into an empty database (its wall time, start-up included), and a cold
``drawlab run`` into a new database and output folder, then one changed test (one
repetition of the first scheme simulated again with another seed) and ``--replace``.
Each run against the temporary Prefect server, and against a warm ``drawlab server`` the
bench starts (``DRAWLAB_BENCH_SCALE_SERVERS=temporary`` leaves the warm one out). Each run
is a process of its own (``DRAWLAB_NO_WARM_RUNNER=1``), so that ``os.wait4`` measures the
run itself: here the warm server saves the server's start, not the imports (the warm
runner's gain is the ``pipeline`` case's).

Per run: wall time [s]; compute [s], the summed ``run_step.seconds`` of the run's steps that
ran, in total and per step kind (failed steps apart: count, seconds, reasons); overhead =
wall - compute; CPU [s] (user + system of the process and its reaped children, from
``os.wait4``); the ingest phase's wall inside the flow (from the run's ``pipeline_run.started_at`` to
the last ingest step's progress line, stamped as it is printed); peak
memory, ``ru_maxrss`` of the ``drawlab`` process from ``os.wait4`` (the largest resident set
of that process and of the children it reaped, such as the temporary Prefect server: a
maximum, not a sum; a warm server is not its child and is not counted); the figures the
report drew (new entries in ``out/report/.figure-cache/``) and the figure files whose bytes
changed. Targets: a cold run's wall at most twice its compute (a failed step
misses it; not judged when the summed steps exceed the wall, as overlapping steps then
count their waits for each other: SQLite's one writer, the connection pool); the ingest
phase inside the flow at most 3 times ``drawlab ingest`` of the same tests; after one
change, only that scheme's figures and the overview redrawn.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import re
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from datetime import date
from pathlib import Path

import numpy as np

from pipeline.labfiles.simulated import simulate_batch, write_test
from pipeline.model.synthetic import Layout, SchemeSpec, simulate_test, table1_schemes

SIZES, QUICK_SIZES = (30, 100), (6, 12)
SIZES_ENV, SERVERS_ENV = "DRAWLAB_BENCH_SCALE_SIZES", "DRAWLAB_BENCH_SCALE_SERVERS"
REPETITIONS, SEED, CHANGE_SEED = 3, 2013, 7013
LAYOUT = Layout(markers_per_side=34)  # 12 levels x 69 markers = 828 a test, as the issue's archive (~820)
STEP_KINDS = ("ingest", "fit", "contour", "grid", "report")
WALL_PER_COMPUTE_TARGET = 2.0  # a cold run: wall at most twice its summed steps
INGEST_RATIO_TARGET = 3.0  # the flow's ingest phase: at most 3 x `drawlab ingest` of the same tests
FIGURE_CACHE = Path("report") / ".figure-cache"
FIGURES = Path("report") / "figures"


def parse_sizes(text: str) -> tuple[int, ...]:
    """``"30,100"`` -> (30, 100); ValueError naming the bad item."""
    sizes = []
    for item in text.split(","):
        if not item.strip().isdigit() or int(item) < 1:
            raise ValueError(f"{item.strip()!r} is not a whole number of schemes >= 1")
        sizes.append(int(item))
    return tuple(sizes)


def chosen_sizes(quick: bool, sizes: tuple[int, ...] | None = None) -> tuple[int, ...]:
    if sizes:
        return tuple(sizes)
    if os.environ.get(SIZES_ENV):
        return parse_sizes(os.environ[SIZES_ENV])
    return QUICK_SIZES if quick else SIZES


def scale_schemes(n: int) -> list[SchemeSpec]:
    """``n`` schemes of distinct (dip, ore width): dips 45-54 deg, widths from 16 cm in 2 cm
    steps; parameters (dm) cycle through Table 1's six, z_L recorded in every test."""
    table = table1_schemes()
    return [SchemeSpec(dip_deg=float(45 + i % 10), ore_width_mm=160.0 + 20.0 * (i // 10),
                       params=replace(table[i % len(table)].params, dip_deg=float(45 + i % 10)))
            for i in range(n)]


def write_archive(folder: Path, n: int) -> list[SchemeSpec]:
    """The archive of ``n`` schemes x REPETITIONS tests under ``folder`` (seeded); its schemes."""
    specs = scale_schemes(n)
    simulate_batch(folder, specs, repetitions=REPETITIONS, seed=SEED, layout=LAYOUT)
    return specs


def change_one_test(archive: Path, spec: SchemeSpec) -> str:
    """Rewrite repetition 1 of ``spec`` (the archive's first scheme) from another seed; its test id."""
    test = simulate_test(spec, 1, LAYOUT, np.random.default_rng([CHANGE_SEED, 0, 1]), date(2018, 5, 14))
    write_test(archive / test.meta["test_id"], test)
    return test.meta["test_id"]


# --- a command in a fresh process --------------------------------------------------------


@dataclass
class Finished:
    """A finished subprocess: wall [s], peak RSS [KiB], exit code, and its output lines stamped
    with the ``time.perf_counter()`` at which each was read; CPU [s], user + system, its own and
    its reaped children's."""

    wall_s: float
    max_rss_kib: int
    exit_code: int
    lines: list[tuple[float, str]] = field(default_factory=list)
    cpu_s: float = 0.0
    started_epoch: float = 0.0  # time.time() at the start [s since the epoch]: the lines' origin

    def last(self, pattern: str) -> float | None:
        return next((t for t, line in reversed(self.lines) if re.search(pattern, line)), None)

    def tail(self, n: int = 5) -> str:
        return "\n".join(line for _, line in self.lines[-n:])


def run_measured(command: list[str], env: dict, cwd: Path) -> Finished:
    """Run ``command``; its wall time, ``ru_maxrss`` (os.wait4) and stamped stdout/stderr lines."""
    lines: list[tuple[float, str]] = []
    started, t0 = time.time(), time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            env=env, cwd=cwd, text=True, bufsize=1)

    def read(stream) -> None:
        for line in stream:
            lines.append((time.perf_counter(), line.rstrip("\n")))

    readers = [threading.Thread(target=read, args=(s,), daemon=True) for s in (proc.stdout, proc.stderr)]
    for r in readers:
        r.start()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen must not wait again
    for r in readers:
        r.join()
    lines.sort(key=lambda item: item[0])
    return Finished(wall_s=wall, max_rss_kib=int(usage.ru_maxrss), exit_code=proc.returncode,
                    lines=[(t - t0, line) for t, line in lines], cpu_s=usage.ru_utime + usage.ru_stime,
                    started_epoch=started)


def drawlab(*args: str) -> list[str]:
    return [str(Path(sys.executable).with_name("drawlab")), *args]


# --- what a run did -------------------------------------------------------------------------


def run_compute(db_path: Path) -> dict:
    """The last run's summed seconds of the steps that ran, in total and per step kind; its
    failed steps apart (their seconds are mostly waiting: a lock, a pool), with their reasons."""
    with sqlite3.connect(db_path) as db:
        run_id, started_at = db.execute("SELECT run_id, started_at FROM pipeline_run ORDER BY run_id DESC "
                                        "LIMIT 1").fetchone()
        rows = db.execute("SELECT step, status, COALESCE(seconds, 0), reason FROM run_step WHERE run_id = ?",
                          (run_id,)).fetchall()
    steps = {kind: sum(sec for step, status, sec, _ in rows if step == kind and status == "ran")
             for kind in STEP_KINDS}
    failed = [(step, sec, (reason or "").splitlines()[0][:120] if reason else "") for step, status, sec, reason in rows
              if status == "failed"]
    reasons = Counter(f"{step}: {reason}" for step, _, reason in failed)
    ran = Counter(step for step, status, _, _ in rows if status == "ran")
    started = dt.datetime.fromisoformat(started_at).replace(tzinfo=dt.timezone.utc).timestamp()  # stored UTC
    return dict(run_id=run_id, run_started_epoch=started, compute_s=sum(steps.values()), steps_s=steps,
                ran_by_step=dict(ran),
                steps_ran=sum(ran.values()), steps_failed=len(failed),
                failed_s=sum(sec for _, sec, _ in failed), failed_reasons=dict(reasons.most_common(3)))


def figure_state(out: Path) -> tuple[set[str], dict[str, str]]:
    """The figure cache's entries and each report figure file's SHA-256."""
    cache = {p.name for p in (out / FIGURE_CACHE).glob("*.png")}
    files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (out / FIGURES).glob("*.png")}
    return cache, files


def figure_slug(label: str) -> str:
    """A scheme label as the report writes it in figure file names (document._slug)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label)


def ingest_phase_s(done: Finished, run_started_epoch: float) -> float | None:
    """The flow's ingest phase [s]: from its run's ``pipeline_run.started_at`` (recorded as the
    flow begins, before any ingest) to the last ingest progress line as it was printed (None
    when nothing was ingested). No Prefect log line needed: its settings stay as a user's."""
    end = done.last(r"^\s+ingest\s+\[\d+/\d+\]")
    return None if end is None else done.started_epoch + end - run_started_epoch


def measure_run(work: Path, env: dict) -> dict:
    """``drawlab run`` of ``work/data`` into ``work/bench.db`` and ``work/out`` in a fresh process."""
    before = figure_state(work / "out")
    done = run_measured(drawlab("run", "--data", str(work / "data"), "--db", f"sqlite:///{work / 'bench.db'}",
                                "--out", str(work / "out"), "--replace"), env, work)
    if done.exit_code != 0:  # e.g. one scheme's fit failed: the run is still measured, and said so
        print(f"note: drawlab run exited {done.exit_code} on {work / 'data'}:\n{done.tail()}")
        if not (work / "bench.db").exists():
            raise RuntimeError(f"drawlab run exited {done.exit_code} and recorded no run:\n{done.tail()}")
    after = figure_state(work / "out")
    compute = run_compute(work / "bench.db")
    changed = sorted(name for name, digest in after[1].items() if before[1].get(name) != digest)
    return dict(seconds=done.wall_s, **compute, overhead_s=done.wall_s - compute["compute_s"],
                ingest_phase_s=ingest_phase_s(done, compute["run_started_epoch"]), peak_rss_mb=done.max_rss_kib / 1024, cpu_s=done.cpu_s,
                figures_drawn=len(after[0] - before[0]), figures_total=len(after[0]), figures_changed=changed,
                exit_code=done.exit_code)


def measure_ingest(archive: Path, work: Path, env: dict) -> dict:
    """``drawlab ingest ARCHIVE --db NEW.db``: wall [s] (start-up included), peak RSS."""
    done = run_measured(drawlab("ingest", str(archive), "--db", f"sqlite:///{work / 'ingest.db'}"), env, work)
    if done.exit_code != 0:
        raise RuntimeError(f"drawlab ingest exited {done.exit_code}:\n{done.tail()}")
    return dict(seconds=done.wall_s, peak_rss_mb=done.max_rss_kib / 1024, cpu_s=done.cpu_s, exit_code=done.exit_code)


# --- the case -------------------------------------------------------------------------------


def _row(method: str, n: int, seconds: float, **extra) -> dict:
    from pipeline.bench.common import row

    return row("scale", method, None, n, seconds, None, schemes=n, tests=n * REPETITIONS,
               markers=n * REPETITIONS * LAYOUT.n_levels * (2 * LAYOUT.markers_per_side + 1), **extra)


def _servers(env: dict):
    from pipeline.bench.pipeline import pipeline_servers as _pipeline_servers

    wanted = {s.strip() for s in os.environ.get(SERVERS_ENV, "temporary,warm").split(",") if s.strip()}
    for name, server_env in _pipeline_servers():
        if name in wanted:
            yield name, {**server_env, **env}
        if not wanted - {"temporary"}:
            return  # the warm server is never started when it is not wanted


def bench_scale(quick: bool, sizes: tuple[int, ...] | None = None) -> list[dict]:
    """Rows: per size one ``drawlab ingest``, and per server a cold run and a one-change run."""
    sizes = chosen_sizes(quick, sizes)
    # output lines as printed, to stamp them; each run in a process of its own (not the warm
    # runner), so that wait4 gives the run's own CPU time and peak memory
    env = {"PYTHONUNBUFFERED": "1", "DRAWLAB_NO_WARM_RUNNER": "1"}
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="drawlab-bench-scale-") as tmp:
        tmp = Path(tmp)
        specs = {n: write_archive(tmp / f"archive-{n}", n) for n in sizes}
        ingest_s = {}
        for n in sizes:
            (tmp / f"ingest-{n}").mkdir()
            r = measure_ingest(tmp / f"archive-{n}", tmp / f"ingest-{n}", {**os.environ, **env})
            ingest_s[n] = r["seconds"]
            rows.append(_row("drawlab ingest", n, r.pop("seconds"), server="-", **r))
        for server, server_env in _servers(env):
            for n in sizes:
                work = tmp / f"run-{server}-{n}"
                shutil.copytree(tmp / f"archive-{n}", work / "data")
                cold = measure_run(work, server_env)
                rows.append(_row("cold", n, cold.pop("seconds"), server=server, **cold))
                changed_test = change_one_test(work / "data", specs[n][0])
                one = measure_run(work, server_env)
                rows.append(_row("one change", n, one.pop("seconds"), server=server, changed_test=changed_test,
                                 changed_scheme=specs[n][0].scheme_code(), **one))
    judge(rows, [s.scheme_code() for s in specs[max(sizes)]])
    return rows


def judge(rows: list[dict], labels: list[str]) -> None:
    """Set each row's target and verdict; ``labels``: every scheme label of the largest archive."""
    ingest = {r["schemes"]: r["seconds"] for r in rows if r["method"] == "drawlab ingest"}
    cold_drawn = {(r["server"], r["schemes"]): r["figures_drawn"] for r in rows if r["method"] == "cold"}
    for r in rows:
        if r["method"] == "cold":
            r["wall_per_compute"] = r["seconds"] / r["compute_s"] if r["compute_s"] else None
            r["target_wall"] = f"wall <= {WALL_PER_COMPUTE_TARGET:g} x compute"
            # steps that overlap count their waits for each other (SQLite's one writer, the pool):
            # summed, they can exceed the wall, and then the ratio says nothing of the overhead
            r["target_wall_met"] = (None if r["compute_s"] > r["seconds"] else
                                    bool(r["wall_per_compute"] is not None and not r["steps_failed"]
                                         and r["wall_per_compute"] <= WALL_PER_COMPUTE_TARGET))
            phase = r["ingest_phase_s"]
            r["ingest_ratio"] = None if phase is None else phase / ingest[r["schemes"]]
            r["target_ingest"] = f"ingest phase in the flow <= {INGEST_RATIO_TARGET:g} x drawlab ingest"
            r["target_ingest_met"] = bool(r["ingest_ratio"] is not None and r["ingest_ratio"] <= INGEST_RATIO_TARGET)
        elif r["method"] == "one change":
            others = [figure_slug(s) for s in labels if s != r["changed_scheme"]]
            mine = figure_slug(r["changed_scheme"])
            # a figure file of another scheme carries its label after an underscore (iez_D46-W16.png)
            foreign = [f for f in r["figures_changed"]
                       if mine not in f and any(re.search(rf"_{re.escape(o)}\.png$", f) for o in others)]
            r["figures_foreign"] = foreign
            r["cold_figures_drawn"] = cold_drawn[(r["server"], r["schemes"])]
            r["target_figures"] = "only the changed scheme's figures and the overview redrawn"
            r["target_figures_met"] = bool(not foreign and r["figures_drawn"] < r["cold_figures_drawn"])


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _names(names: list[str], shown: int = 6) -> str:
    if not names:
        return "none"
    return ", ".join(names[:shown]) + (f", ... ({len(names)} in all)" if len(names) > shown else "")


def print_targets(rows: list[dict]) -> None:
    ingest = {r["schemes"]: r["seconds"] for r in rows if r["method"] == "drawlab ingest"}
    for r in rows:
        where = f"{r['schemes']} schemes, {r['server']} server"
        if r["method"] == "cold":
            verdict = {True: "MET", False: "MISSED", None: "NOT JUDGED"}[r["target_wall_met"]]
            print(f"target {verdict}: cold run ({where}) {r['target_wall']}: {r['seconds']:.1f} s against "
                  f"{r['compute_s']:.1f} s ({_fmt(r['wall_per_compute'], '.2f')}x; CPU {r['cpu_s']:.1f} s)"
                  + (": the summed steps exceed the wall, so they hold waits for each other" if verdict == "NOT JUDGED"
                     else ""))
            phase, ingest_ratio = _fmt(r["ingest_phase_s"], ".1f"), _fmt(r["ingest_ratio"], ".1f")
            print(f"target {'MET' if r['target_ingest_met'] else 'MISSED'}: {r['target_ingest']} ({where}): "
                  f"{phase} s against {ingest[r['schemes']]:.1f} s ({ingest_ratio}x; ingest steps sum "
                  f"{r['steps_s']['ingest']:.1f} s)")
        if r.get("steps_failed"):
            print(f"  {r['method']} ({where}): {r['steps_failed']} steps FAILED ({r['failed_s']:.0f} s summed, not "
                  "in compute; a failed step does not meet the wall target): "
                  + "; ".join(f"{n} x {reason}" for reason, n in r["failed_reasons"].items()))
        if r["method"] == "one change":
            print(f"target {'MET' if r['target_figures_met'] else 'MISSED'}: one change ({where}, "
                  f"{r['changed_test']}) {r['target_figures']}: {r['figures_drawn']} drawn of "
                  f"{r['figures_total']} (the cold run drew {r['cold_figures_drawn']}), changed files: {_names(r['figures_changed'])}"
                  + (f"; other schemes': {_names(r['figures_foreign'])}" if r["figures_foreign"] else ""))
            if r.get("ran_by_step", {}).get("fit", 0) > 1:  # the cold run's failed schemes, analysed again
                print(f"  one change ({where}): {r['ran_by_step']['fit']} schemes analysed, not one: the cold "
                      "run's failed fits were run again, so their figures were redrawn too")
    print(f"  load average {os.getloadavg()[0]:.2f}; peak memory is the drawlab process's ru_maxrss (with its "
          "reaped children, a maximum), not a warm server's")


def plot_scale(rows: list[dict], out: Path) -> Path:
    """Two panels against the number of schemes (log x): wall (solid) and compute (dashed)
    [s], log y; peak memory [MB], linear y from 0."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import ScalarFormatter

    fig = Figure(figsize=(10, 4.6))
    FigureCanvasAgg(fig)
    times, memory = fig.subplots(1, 2)
    runs = sorted({(r["method"], r["server"]) for r in rows if r["method"] != "drawlab ingest"})
    for (method, server), marker in zip(runs, "osd^v<>"):
        mine = sorted((r for r in rows if (r["method"], r["server"]) == (method, server)), key=lambda r: r["schemes"])
        n = [r["schemes"] for r in mine]
        label = f"{method}, {server} server"
        wall = times.loglog(n, [r["seconds"] for r in mine], f"{marker}-", label=label)[0]
        times.loglog(n, [r["compute_s"] for r in mine], f"{marker}--", color=wall.get_color(), alpha=0.7)
        memory.semilogx(n, [r["peak_rss_mb"] for r in mine], f"{marker}-", color=wall.get_color(), label=label)
    mine = sorted((r for r in rows if r["method"] == "drawlab ingest"), key=lambda r: r["schemes"])
    times.loglog([r["schemes"] for r in mine], [r["seconds"] for r in mine], "k:x", label="drawlab ingest")
    memory.semilogx([r["schemes"] for r in mine], [r["peak_rss_mb"] for r in mine], "k:x", label="drawlab ingest")
    memory.set_ylim(bottom=0)
    sizes = sorted({r["schemes"] for r in rows})
    for ax, ylabel in ((times, "seconds"), (memory, "peak RSS of the drawlab process [MB]")):
        ax.set_xlabel(f"schemes ({REPETITIONS} tests of {LAYOUT.n_levels * (2 * LAYOUT.markers_per_side + 1)} "
                      "markers each)")
        ax.set_ylabel(ylabel)
        ax.set_xticks(sizes)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter("")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left" if ax is times else "lower right")
    times.yaxis.set_major_formatter(ScalarFormatter())
    times.set_title("drawlab run: wall (solid) and summed step seconds (dashed)", fontsize=9)
    memory.set_title("peak memory (ru_maxrss)", fontsize=9)
    fig.tight_layout()
    path = Path(out) / "bench_scale.png"
    fig.savefig(path, dpi=110)
    return path
