"""Stopping a run in this process at once: the task threads, and their SQL.

``stop_tasks`` (safe in a signal handler) raises ``StopRun`` in every thread running one
of our tasks, at its next Python instruction (a fit is Python calling numpy, so within
moments), and from then on ``refuse_sql_when_stopping`` (a ``before_cursor_execute``
listener) fails any SQL statement of such a thread. Every transaction they hold rolls
back, so the main thread can record the stop. A thread inside ``finishing`` (a commit and
the file removals that go with it) is stopped as it leaves, not inside. No Prefect here:
``flows`` wires it in.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from collections.abc import Iterator


class StopRun(BaseException):
    """Raised in a task's thread when the run is being stopped (not an Exception: nothing
    catches it on the way, and every transaction it leaves rolls back)."""


_STOPPING = threading.Event()
_TASK_THREADS: set[int] = set()
_FINISHING: set[int] = set()  # task threads inside ``finishing``
_TASK_THREADS_LOCK = threading.Lock()


@contextlib.contextmanager
def stoppable() -> Iterator[None]:
    """Mark the calling thread as running one of our tasks while inside."""
    if _STOPPING.is_set():
        raise StopRun("the run is stopping")
    ident = threading.get_ident()
    with _TASK_THREADS_LOCK:
        _TASK_THREADS.add(ident)
    try:
        yield
    finally:
        with _TASK_THREADS_LOCK:
            _TASK_THREADS.discard(ident)


@contextlib.contextmanager
def finishing() -> Iterator[None]:
    """A short step that, once begun, ends before a stop lands: a commit and the removal of
    the files whose rows it deleted, so rows and files agree. A stop asked meanwhile is
    raised (``StopRun``) as the block ends; ``wait_for_tasks`` still waits for the thread."""
    ident = threading.get_ident()
    with _TASK_THREADS_LOCK:
        _FINISHING.add(ident)
    try:
        yield
    finally:
        with _TASK_THREADS_LOCK:
            _FINISHING.discard(ident)
    if _STOPPING.is_set() and ident in _TASK_THREADS:
        raise StopRun("the run is stopping")


def stop_tasks() -> int:
    """Stop this process's running tasks now; the number of threads told to stop.

    Safe to call from a signal handler. Each task thread gets ``StopRun`` at its next
    Python instruction (a fit is Python calling numpy, so that is within moments), and
    from now on any SQL statement of a task raises ``StopRun``.
    """
    _STOPPING.set()
    with _TASK_THREADS_LOCK:
        threads = list(_TASK_THREADS - _FINISHING)
    for ident in threads:
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(ident), ctypes.py_object(StopRun))
    return len(threads)


def refuse_sql_when_stopping(*_args) -> None:
    ident = threading.get_ident()
    if _STOPPING.is_set() and ident in _TASK_THREADS and ident not in _FINISHING:
        raise StopRun("the run is stopping")


def wait_for_tasks(timeout_s: float) -> bool:
    """Wait until no thread is inside a task (True) or ``timeout_s`` has passed (False)."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with _TASK_THREADS_LOCK:
            if not _TASK_THREADS:
                return True
        time.sleep(0.02)
    return False


def stopping() -> bool:
    return _STOPPING.is_set()


_RUN_BEGUN = threading.Event()


def note_run_begun() -> None:
    """Called as a run's flow begins, before it records the run: a stop from then on may find
    a run of this process to mark; a stop before it (the Prefect server still starting) has none."""
    _RUN_BEGUN.set()


def run_begun() -> bool:
    return _RUN_BEGUN.is_set()


@contextlib.contextmanager
def noticing_ctrl_c() -> Iterator[list[int]]:
    """Inside, a Ctrl-C (SIGINT) is noted in the yielded list and then raises KeyboardInterrupt
    as usual: for a callee that catches it and returns as if it had ended (Prefect's
    ``serve``), so the caller can still exit 130. Main thread only."""
    import signal

    noticed: list[int] = []

    def on_sigint(signum, frame) -> None:
        noticed.append(signum)
        signal.default_int_handler(signum, frame)

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield noticed
    finally:
        signal.signal(signal.SIGINT, previous)
