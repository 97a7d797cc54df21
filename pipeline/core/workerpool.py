"""Worker processes that leave nothing behind: the report's figures and the runs' analyses.

``process_pool(workers, preload)`` is a ``spawn`` pool whose workers ignore Ctrl-C (the
terminal sends it to the whole process group; the parent decides), end as soon as their
parent is gone (a watchdog thread on the parent's sentinel: the parent's ``os._exit``
after a stop, or a SIGKILL) and import ``preload`` as they start, not in their first job.
``kill_workers`` ends a pool's workers at once, for a failure or a stop in the parent.

``spawn``, not ``fork``: the parent is a Prefect task thread of a process with other
threads (Prefect's, SQLAlchemy's, OpenBLAS's), whose held locks ``fork`` would copy.
A run that has workers of its own lends them while they would idle (``lend``; the analyses'
pool during the grids and the report): ``lent`` gives other code of the process (the
report's figures) their ``submit`` and count, with no start-up to pay.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
from collections.abc import Callable, Iterator

from pipeline.core.errors import UserError


def process_pool(workers: int, preload: tuple[str, ...] = ()) -> concurrent.futures.ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes, each importing ``preload`` (module names) first."""
    import multiprocessing

    return concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                  initializer=start_worker, initargs=(tuple(preload),))


def start_worker(preload: tuple[str, ...] = ()) -> None:
    """In each worker: ignore Ctrl-C, end with this worker's parent, import ``preload`` now."""
    import importlib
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
    for name in preload:  # the worker's start-up, not its first job's
        importlib.import_module(name)


def kill_workers(pool: concurrent.futures.ProcessPoolExecutor) -> None:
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


def asked_workers(env: str, what: str) -> int | None:
    """The worker count in environment variable ``env`` (None: unset); a one-line error
    naming the variable when it is not a whole number ≥ 1."""
    raw = os.environ.get(env, "").strip()
    if not raw:
        return None
    try:
        asked = int(raw)
    except ValueError:
        asked = 0
    if asked < 1:
        raise UserError(f"{env}={raw!r}: not a whole number ≥ 1 of processes that {what} (1: in drawlab's own process)")
    return asked


def idle_cores(load: float | None = None) -> int:
    """Cores not kept busy by others: the cores less the 1-minute load average beyond this
    process's own (``load`` given: that load average)."""
    cpus = os.cpu_count() or 1
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (OSError, AttributeError):  # no load average here: take the cores as idle
            load = 0.0
    return int(cpus - max(load - 1.0, 0.0) + 0.5)  # this process's own core counts as idle


def may_start_processes() -> bool:
    """False in a daemonic process (a Dask worker's, ``drawlab run --dask``): those may not
    start processes of their own."""
    import multiprocessing

    return not multiprocessing.current_process().daemon


_LENT: list[tuple[Callable[..., concurrent.futures.Future], int]] = []


@contextlib.contextmanager
def lend(submit: Callable[..., concurrent.futures.Future], workers: int) -> Iterator[None]:
    """Inside, ``lent()`` is ``(submit, workers)``: ``submit(fn, *args)`` runs ``fn`` in one of
    ``workers`` live worker processes (a module-level function and picklable arguments)."""
    _LENT.append((submit, workers))
    try:
        yield
    finally:
        _LENT.remove((submit, workers))


def lent() -> tuple[Callable[..., concurrent.futures.Future], int] | None:
    """The workers lent to this process now (``lend``), or None."""
    return _LENT[-1] if _LENT else None
