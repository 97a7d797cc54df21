"""The report's missed figures drawn in worker processes when there are enough of them.

``draw_jobs(jobs, worker_count(len(jobs)))`` yields ``(job, png)`` as each figure is
drawn; a job is anything with ``name`` (a ``pipeline.publish.figures`` function) and ``pickled``
(its arguments as the cache keyed them). Few jobs are drawn here, one after another;
from ``MIN_POOL_FIGURES`` on, when cores are idle (or with ``DRAWLAB_REPORT_WORKERS`` ≥ 2),
they go to a pool of at most ``os.cpu_count()`` processes. Both ways draw from the same
pickled arguments with the same code, so the PNG bytes are the same.

Start method ``spawn``: the report runs in a Prefect task thread of a process with other
threads (Prefect's, SQLAlchemy's), where ``fork`` copies locks held by those threads;
``forkserver`` would keep a server process alive for the rest of this process's life,
with a preload list shared by all of this process's users of it, to save each worker
its ~1.5 s of imports. Nothing is left behind: a worker ignores Ctrl-C (the terminal
sends it to the whole process group; this process decides), its watchdog thread ends
it as soon as this process is gone (``os._exit`` as ``stop_on_ctrl_c`` ends a run, or a
kill), and a failure, ``StopRun`` or Ctrl-C here kills the workers before the error
goes on. After a figure's error the
figures before it are still drawn and kept, the later ones are not, and the first error in
the jobs' order is raised: what drawing them here one after another would do.
As with any ``spawn`` pool, a script of one's own that writes a report must start its
work under ``if __name__ == "__main__":`` (the workers import the script's module).
"""

from __future__ import annotations

import concurrent.futures
import os
from collections.abc import Iterable, Iterator
from typing import Protocol

from pipeline.core.errors import UserError

WORKERS_ENV = "DRAWLAB_REPORT_WORKERS"  # 1: draw in this process; N ≥ 2: a pool of at most N
#: Fewer missed figures than this are drawn here. A worker starts in ~1.5 s (matplotlib's
#: and SciPy's imports, its first figure's fonts), a figure takes ~0.3 s of CPU: on two
#: idle cores two workers win from ~10 figures on, with a margin; a one-scheme change
#: (4 figures) never starts them.
MIN_POOL_FIGURES = 16
_POLL_S = 0.2  # the waiting thread runs Python this often, so StopRun reaches it


class Job(Protocol):
    name: str
    pickled: bytes


def worker_count(n_jobs: int, load: float | None = None) -> int:
    """Worker processes for ``n_jobs`` missed figures: 0 draws them in this process.

    ``DRAWLAB_REPORT_WORKERS`` set: that many at most. Otherwise a pool only from
    ``MIN_POOL_FIGURES`` on, and no more workers than the cores that are idle besides this
    process's own (``load``: the 1-minute load average, which counts this process): cores
    that others keep busy are not ours to take, and workers there only add their start-up.
    Always 0 in a daemonic process (a Dask worker's, ``drawlab run --dask``): those may
    not start processes of their own.
    """
    import multiprocessing

    raw = os.environ.get(WORKERS_ENV, "").strip()
    cpus = os.cpu_count() or 1
    if raw:
        try:
            asked = int(raw)
        except ValueError:
            asked = 0
        if asked < 1:
            raise UserError(f"{WORKERS_ENV}={raw!r}: not a whole number ≥ 1 of processes that draw the report's "
                            "figures (1: in drawlab's own process)")
        workers = min(asked, cpus, n_jobs)
    else:
        if load is None:
            try:
                load = os.getloadavg()[0]
            except (OSError, AttributeError):  # no load average here: take the cores as idle
                load = 0.0
        idle = int(cpus - max(load - 1.0, 0.0) + 0.5)  # this process's own core counts as idle
        workers = min(cpus, n_jobs, idle) if n_jobs >= MIN_POOL_FIGURES else 0
    return workers if workers >= 2 and not multiprocessing.current_process().daemon else 0


def draw_pickled(name: str, pickled: bytes) -> bytes:
    """``pipeline.publish.figures.NAME`` called with the arguments of ``pickled`` (the cache key's pickle)."""
    import pickle

    from pipeline.publish import figures

    _name, args, items = pickle.loads(pickled)
    return getattr(figures, name)(*args, **dict(items))


def draw_jobs(jobs: Iterable[Job], workers: int) -> Iterator[tuple[Job, bytes]]:
    """Draw every job, in a pool of ``workers`` processes (0: here); ``(job, png)`` as each is done."""
    jobs = list(jobs)
    if not workers:
        for job in jobs:
            yield job, draw_pickled(job.name, job.pickled)
        return
    yield from _draw_in_pool(jobs, workers)


def _draw_in_pool(jobs: list[Job], workers: int) -> Iterator[tuple[Job, bytes]]:
    import multiprocessing

    pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=_start_worker)
    finished = False
    try:
        futures = [pool.submit(draw_pickled, job.name, job.pickled) for job in jobs]
        order = {future: i for i, future in enumerate(futures)}
        waiting, first_failed = set(futures), len(futures)
        while waiting:
            done, waiting = concurrent.futures.wait(waiting, timeout=_POLL_S,
                                                    return_when=concurrent.futures.FIRST_EXCEPTION)
            for future in sorted(done, key=order.get):
                if future.exception() is None:
                    yield jobs[order[future]], future.result()
                else:
                    first_failed = min(first_failed, order[future])
            # after an error only the figures before it are waited for, as drawing here would have drawn them
            for future in (f for f in waiting if order[f] > first_failed):
                future.cancel()
            waiting = {f for f in waiting if order[f] < first_failed}
        if first_failed < len(futures):
            futures[first_failed].result()  # its own error (the worker's traceback as __cause__)
        finished = True
    finally:
        if not finished:  # an error, StopRun, Ctrl-C or the caller gave up: no worker goes on drawing
            _kill_workers(pool)
        pool.shutdown(wait=finished, cancel_futures=True)


def _kill_workers(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Kill the pool's workers and wait until each has ended: reaped here, or by the pool's
    own thread (then ``join`` returns at once)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # no public way before Python 3.14
    for process in processes:
        try:
            process.kill()
        except (OSError, ValueError, AttributeError):  # already gone
            pass
    for process in processes:
        try:
            process.join(5.0)
        except (OSError, ValueError, AssertionError):
            pass


def _start_worker() -> None:
    """In each worker: ignore Ctrl-C, end with this worker's parent, import the drawing code now."""
    import multiprocessing
    import multiprocessing.connection
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        def end_with_parent() -> None:
            multiprocessing.connection.wait([parent.sentinel])  # readable once the parent's end closes
            os._exit(1)

        threading.Thread(target=end_with_parent, name="end-with-parent", daemon=True).start()
    from pipeline.publish import figures  # noqa: F401  (matplotlib: the worker's start-up, not its first figure)
