"""The schemes' analyses computed in worker processes, the database kept in this one.

The fits are Python holding the GIL: in task threads, two cores did the work of one. While
``analysis_workers(n)`` is open (the run's flow opens it around its analyses), ``compute``
sends a scheme's pure analysis (``analyse_scheme``: its ``SchemeData`` in, its
``SchemeAnalysis`` out, both pickled, ~0.1 MB each) to a pool of worker processes; reading
the markers and storing the results stay in the task's thread here, so the database has one
writer per scheme as before, and a stop rolls back as before.

The workers are ``pipeline.core.workerpool``'s: they ignore Ctrl-C and end as soon as this
process is gone (its ``os._exit`` after a stop, or a SIGKILL), so a stopped or killed run
leaves no worker computing. The waiting thread wakes every ``POLL_S`` so a ``StopRun`` reaches
it. A worker that dies (killed, out of memory) breaks the pool: the pool is made anew and
each scheme it held is tried once more; a scheme whose second try dies too fails with the
reason, and the run goes on.

The flow keeps the block open through the grids and the report, whose figures borrow the
workers (``pipeline.core.workerpool.lend``) rather than start their own.

How many: one a core, at most one a scheme, none for a single scheme (a worker's start-up,
~2 s of imports, buys nothing then) nor in a daemonic process (a Dask worker's);
``DRAWLAB_ANALYSIS_WORKERS=N`` sets it (1: in the task's thread, as before).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool

from pipeline.core.workerpool import asked_workers, kill_workers, lend, may_start_processes, process_pool

WORKERS_ENV = "DRAWLAB_ANALYSIS_WORKERS"
POLL_S = 0.2  # the waiting thread runs Python this often, so StopRun reaches it
PRELOAD = ("pipeline.analysis.scheme",)  # SciPy's and the model's imports, at the worker's start


class WorkerDied(RuntimeError):
    """The worker process analysing a scheme died, twice."""


def worker_count(n_schemes: int) -> int:
    """Worker processes for ``n_schemes`` analyses: 0 computes them in the task threads."""
    asked = asked_workers(WORKERS_ENV, "analyse the schemes")
    workers = min(asked if asked is not None else os.cpu_count() or 1, n_schemes)
    return workers if workers >= 2 and may_start_processes() else 0


def _analyse(data, unit: str, laws):
    from pipeline.analysis.scheme import analyse_scheme

    return analyse_scheme(data, unit, laws=laws)


class AnalysisWorkers:
    """A pool of ``workers`` processes, made at the first scheme and anew after a worker died."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self.replaced = 0  # pools made anew after a worker died

    def _current(self) -> concurrent.futures.ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = process_pool(self.workers, preload=PRELOAD)
            return self._pool

    def _discard(self, broken: concurrent.futures.ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is broken:  # another thread may have replaced it already
                self._pool = None
                self.replaced += 1
        broken.shutdown(wait=False, cancel_futures=True)

    def compute(self, data, unit: str, laws=None):
        """``analyse_scheme(data, unit, laws=laws)`` in a worker (a second worker if the first died)."""
        for attempt in (1, 2):
            pool = self._current()
            try:
                future = pool.submit(_analyse, data, unit, laws)
            except BrokenProcessPool:
                self._discard(pool)
                continue
            try:
                return _wait(future)
            except BrokenProcessPool as exc:
                self._discard(pool)
                if attempt == 2:
                    raise WorkerDied("the worker process analysing it died twice (killed, or out of memory): "
                                     "nothing stored; the next run analyses it again") from exc
        raise WorkerDied("no worker process could be started")

    def submit(self, fn, *args) -> concurrent.futures.Future:
        """``fn(*args)`` in a worker: what the pool lends the report's figures (``workerpool.lend``)."""
        pool = self._current()
        try:
            return pool.submit(fn, *args)
        except BrokenProcessPool:
            self._discard(pool)
            return self._current().submit(fn, *args)

    def close(self, kill: bool = False) -> None:
        """End the workers: at once (``kill``: after a failure or a stop), else when idle."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            if kill:
                kill_workers(pool)
            pool.shutdown(wait=not kill, cancel_futures=True)


def _wait(future: concurrent.futures.Future):
    """The future's result, waking every ``POLL_S`` (a StopRun in this thread lands there
    and gives the future up: the worker ends with the run's process)."""
    try:
        while True:
            done, _ = concurrent.futures.wait([future], timeout=POLL_S)
            if done:
                return future.result()
    except BaseException:
        future.cancel()
        raise


_ACTIVE: AnalysisWorkers | None = None


@contextlib.contextmanager
def analysis_workers(n_schemes: int) -> Iterator[AnalysisWorkers | None]:
    """Inside, ``compute_function()`` sends analyses to worker processes (None: no pool for
    ``n_schemes``, see ``worker_count``). The workers end as the block does (killed when
    it ends with an error or a stop)."""
    global _ACTIVE
    count = worker_count(n_schemes)
    if not count:
        yield None
        return
    workers = AnalysisWorkers(count)
    _ACTIVE = workers
    ended = False
    try:
        with lend(workers.submit, count):  # the report's figures, after the fits, in the same workers
            yield workers
        ended = True
    finally:
        _ACTIVE = None
        workers.close(kill=not ended)


def compute_function() -> Callable | None:
    """What a task computes a scheme's analysis with: the open pool's ``compute``, or None
    (``analyse_scheme`` in the task's thread: no pool open in this process, as for one
    scheme, one core or a Dask worker)."""
    return None if _ACTIVE is None else _ACTIVE.compute
