"""The schemes' analyses in worker processes (``pipeline.run.workers``): the same results as in
this process, a worker that dies costs one retry, and how many workers a batch gets."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from pipeline.analysis import scheme
from pipeline.analysis.scheme import SchemeData, analyse_scheme
from pipeline.core.errors import UserError
from pipeline.core.units import LENGTH_UNITS_M
from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes
from pipeline.run import workers
from pipeline.run.workers import WORKERS_ENV, AnalysisWorkers, analysis_workers, compute_function, worker_count


def scheme_data() -> SchemeData:
    spec = table1_schemes()[1]
    z_l_m = spec.params.z_l * LENGTH_UNITS_M[spec.param_unit]
    tests = tuple(scheme.TestInfo(i, f"T{i}", i + 1, f"{i}" * 64, z_l_m) for i in range(2))
    return SchemeData(1, spec.dip_deg, spec.ore_width_mm / 1000, tests, simulated_observations(spec, Layout(), [41, 42]))


def fingerprint(result) -> list[tuple]:
    """Every fit's method, status and estimates, and every law's log-likelihood."""
    fits = [(i, f.method, f.status, tuple(sorted(f.estimate.items()))) for i, f in result.fits]
    return fits + [(lf.model, lf.loglik) for lf in result.laws]


def test_an_analysis_in_a_worker_is_the_analysis_here():
    data = scheme_data()
    pool = AnalysisWorkers(2)
    try:
        there = pool.compute(data, "dm")
    finally:
        pool.close()
    here = analyse_scheme(data, "dm")
    assert fingerprint(there) == fingerprint(here)  # the same code on the same floats: equal, not close
    assert len(there.iez) == len(here.iez) and all(np.array_equal(a.x_left, b.x_left, equal_nan=True)
                                                   for a, b in zip(there.iez, here.iez))


def test_a_worker_killed_mid_analysis_is_replaced_and_the_scheme_still_analysed():
    data = scheme_data()
    pool = AnalysisWorkers(1)
    killed: list[int] = []

    def kill_the_worker_once_it_computes() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            processes = list((getattr(pool._pool, "_processes", None) or {}).values())
            if processes and processes[0].is_alive():
                time.sleep(2.5)  # past its start-up (imports), inside the fits
                os.kill(processes[0].pid, signal.SIGKILL)
                killed.append(processes[0].pid)
            time.sleep(0.05)

    killer = threading.Thread(target=kill_the_worker_once_it_computes, daemon=True)
    killer.start()
    try:
        result = pool.compute(data, "dm")
    finally:
        pool.close()
    killer.join(5)
    assert killed and pool.replaced == 1, "the worker was not killed while it computed"
    assert fingerprint(result) == fingerprint(analyse_scheme(data, "dm"))


def test_a_scheme_whose_worker_dies_twice_fails_with_the_reason(monkeypatch):
    monkeypatch.setattr(workers, "_analyse", _die)  # pickled by name: the worker runs tests.test_workers._die
    pool = AnalysisWorkers(1)
    try:
        with pytest.raises(workers.WorkerDied, match="died twice"):
            pool.compute(scheme_data(), "dm")
    finally:
        pool.close(kill=True)


def _die(*_args):
    os.kill(os.getpid(), signal.SIGKILL)


def test_how_many_workers_a_batch_gets(monkeypatch):
    monkeypatch.delenv(WORKERS_ENV, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    assert worker_count(1) == 0  # one scheme: a worker's start-up buys nothing
    assert worker_count(3) == 3 and worker_count(30) == 4
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert worker_count(30) == 0  # one core: the task thread computes
    monkeypatch.setenv(WORKERS_ENV, "1")
    assert worker_count(30) == 0
    monkeypatch.setenv(WORKERS_ENV, "3")
    assert worker_count(30) == 3 and worker_count(2) == 2
    monkeypatch.setenv(WORKERS_ENV, "many")
    with pytest.raises(UserError, match=f"{WORKERS_ENV}='many'"):
        worker_count(30)


def test_the_pool_is_there_only_inside_the_block_and_its_workers_end_with_it(monkeypatch):
    monkeypatch.setenv(WORKERS_ENV, "2")
    assert compute_function() is None
    with analysis_workers(5) as pool:
        assert compute_function() == pool.compute
        pool.compute(scheme_data(), "dm")
        processes = list(pool._pool._processes.values())
        assert processes and all(p.is_alive() for p in processes)
    assert compute_function() is None
    assert not any(p.is_alive() for p in processes)
    with analysis_workers(1) as pool:  # a single scheme: no pool
        assert pool is None and compute_function() is None


def test_the_report_draws_its_figures_in_the_runs_workers_while_they_are_lent(monkeypatch):
    """Inside the block the figures need no pool of their own (no start-up), and come out
    byte for byte as drawn here."""
    import pickle

    from pipeline.publish.report import figurepool
    from tests.test_report_figurepool import residual_args

    monkeypatch.setenv(WORKERS_ENV, "2")
    monkeypatch.delenv(figurepool.WORKERS_ENV, raising=False)
    started = []
    real_pool = figurepool.process_pool
    monkeypatch.setattr(figurepool, "process_pool", lambda *a, **k: started.append(a) or real_pool(*a, **k))

    class Job:
        def __init__(self, i):
            self.name, self.pickled = "residual_figure", pickle.dumps(("residual_figure", residual_args(i), []))

    jobs = [Job(i) for i in range(3)]
    with analysis_workers(5):
        assert figurepool.worker_count(len(jobs), load=9.0) == 2  # lent: neither the load nor the minimum counts
        drawn = {id(job): png for job, png in figurepool.draw_jobs(jobs, 2)}
    assert not started, "the figures started a pool of their own"
    here = {id(job): figurepool.draw_pickled(job.name, job.pickled) for job in jobs}
    assert drawn == here
