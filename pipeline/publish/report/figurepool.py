"""The report's missed figures drawn in worker processes when there are enough of them.

``draw_jobs(jobs, worker_count(len(jobs)))`` yields ``(job, png)`` as each figure is
drawn; a job is anything with ``name`` (a ``pipeline.publish.figures`` function) and ``pickled``
(its arguments as the cache keyed them). Few jobs are drawn here, one after another;
from ``MIN_POOL_FIGURES`` on, when cores are idle (or with ``DRAWLAB_REPORT_WORKERS`` ≥ 2),
they go to a pool of at most ``os.cpu_count()`` processes. Both ways draw from the same
pickled arguments with the same code, so the PNG bytes are the same.

The pool is ``pipeline.core.workerpool``'s (``spawn``; workers that ignore Ctrl-C and end
with this process); a failure, ``StopRun`` or Ctrl-C here kills them before the error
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

from pipeline.core.workerpool import asked_workers, idle_cores, kill_workers, lent, may_start_processes, process_pool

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
    ``MIN_POOL_FIGURES`` on (from 2 when the run lends its workers: ``workerpool.lend``),
    and no more workers than the cores that are idle besides this process's own (``load``: the 1-minute load average, which counts this process): cores
    that others keep busy are not ours to take, and workers there only add their start-up.
    Always 0 in a daemonic process (a Dask worker's, ``drawlab run --dask``).
    """
    asked = asked_workers(WORKERS_ENV, "draw the report's figures")
    cpus = os.cpu_count() or 1
    if asked is None and (borrowed := lent()) is not None and n_jobs >= 2:
        return min(borrowed[1], n_jobs)  # the run's own workers, started already: no start-up to pay
    if asked is not None:
        workers = min(asked, cpus, n_jobs)
    else:
        workers = min(cpus, n_jobs, idle_cores(load)) if n_jobs >= MIN_POOL_FIGURES else 0
    return workers if workers >= 2 and may_start_processes() else 0


def draw_pickled(name: str, pickled: bytes) -> bytes:
    """``pipeline.publish.figures.NAME`` called with the arguments of ``pickled`` (the cache key's pickle)."""
    import pickle

    from pipeline.publish import figures

    _name, args, items = pickle.loads(pickled)
    return getattr(figures, name)(*args, **dict(items))


def draw_jobs(jobs: Iterable[Job], workers: int) -> Iterator[tuple[Job, bytes]]:
    """Draw every job, in a pool of ``workers`` processes (0: here); ``(job, png)`` as each is done.

    The run's lent workers (``workerpool.lend``) when there are, else a pool of its own."""
    jobs = list(jobs)
    if not workers:
        for job in jobs:
            yield job, draw_pickled(job.name, job.pickled)
        return
    if (borrowed := lent()) is not None and asked_workers(WORKERS_ENV, "draw the report's figures") is None:
        # not ours to end: after an error only the figures not yet begun are given up
        yield from _draw_with(jobs, borrowed[0], give_up=True)
        return
    # matplotlib's imports: the worker's start-up, not its first figure
    pool = process_pool(workers, preload=("pipeline.publish.figures",))
    finished = False
    try:
        yield from _draw_with(jobs, pool.submit)
        finished = True
    finally:
        if not finished:  # an error, StopRun, Ctrl-C or the caller gave up: no worker goes on drawing
            kill_workers(pool)
        pool.shutdown(wait=finished, cancel_futures=True)


def _draw_with(jobs: list[Job], submit, give_up: bool = False) -> Iterator[tuple[Job, bytes]]:
    """``(job, png)`` as each is drawn through ``submit``; ``give_up``: cancel what has not
    begun when it ends early (a pool of one's own is killed instead, by the caller)."""
    futures = [submit(draw_pickled, job.name, job.pickled) for job in jobs]
    order = {future: i for i, future in enumerate(futures)}
    waiting, first_failed = set(futures), len(futures)
    try:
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
    finally:
        for future in futures if give_up else ():  # an error, a stop: nothing not yet begun is drawn
            future.cancel()
