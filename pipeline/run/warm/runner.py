"""The warm runner beside the warm Prefect server: `drawlab run` without seconds of imports.

A run that has work spends seconds importing Prefect, SciPy, xarray/netCDF4 and
matplotlib before and inside its tasks. `drawlab server start` therefore also starts a
*runner* (the process ``pipeline.cli.warm``): it imports all of that once and then
``serve``s on a Unix socket in the server's home. For each client
(``pipeline.run.warm.client``) it forks a child that becomes that `drawlab` process
(``entry``, the CLI's), already warm, and reports the child's exit status back.

It serves a run only when the child is the process a fresh `drawlab run` would be
(``pipeline.run.warm.protocol.mismatch``, checked here at each request, not only by the
client): the code key was taken from drawlab's files *before* the runner imported them (by
the process that starts it) and is taken again at each request, so a file edited since is
never served from the runner's memory; the module search path, the start-up variables
(``PYTHON*``, the locale, thread counts), the interpreter's flags and the resource limits
must be the client's. A child dies with its runner (``PR_SET_PDEATHSIG``: SIGKILL, as a
killed run, which the next run records ``interrupted``); a client that goes away stops
its child with SIGINT, as a Ctrl-C would.

Threads: the runner's own loop is ``selectors`` on the main thread, but its imports start
threads: OpenBLAS' pool for NumPy and another for SciPy (one thread per further core) and,
with pyarrow (pandas imports it), jemalloc's background purging thread. A fork copies only
the forking thread. OpenBLAS stops its pools before a fork (``pthread_atfork``) and starts
them again at its next call, in the child as in the runner (which makes none: after its
first fork it keeps only its main thread and jemalloc's); jemalloc makes its locks safe
across the fork but does not start its background thread again in the child, which then
returns Arrow's freed memory to the system as it allocates rather than from that thread
(the same results, a slightly different memory profile). No other thread exists at a fork.
"""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import socket
import sys
from collections.abc import Callable
from pathlib import Path

from pipeline.run.warm.protocol import (
    CHILD_ENV,
    CONNECT_TIMEOUT_S,
    EXIT_CHANGED_WHILE_IMPORTING,
    SOCKET_FILE,
    STATE_FILE,
    STOP_WAIT_S,
    code_key,
    code_stamp,
    interpreter,
    mismatch,
    prefect_env,
    recv,
    send,
)

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def libc_prctl() -> Callable[..., int] | None:
    """libc's ``prctl`` on Linux, else None (looked up before any fork: no ``dlopen`` in a child)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    return ctypes.CDLL(None, use_errno=True).prctl


def die_with_parent(parent: int, prctl: Callable[..., int] | None) -> None:
    """In a forked child: be killed (SIGKILL) when the process that forked it dies, and end
    now if it died already (between the fork and the ``prctl`` the child was an orphan)."""
    if prctl is not None and prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        os._exit(1)
    if os.getppid() != parent:
        os._exit(1)


def _main_module(path: str | None) -> None:
    """``__main__`` as the `drawlab` console script makes it (what a ``spawn`` worker imports)."""
    import types

    main = types.ModuleType("__main__")
    main.__file__ = path
    main.__spec__ = None
    main.__builtins__ = __builtins__
    sys.modules["__main__"] = main


def _child(request: dict, fds: list[int], keep: set[int], added_env: dict[str, str], go: int,
           entry: Callable[[], None]) -> None:
    """In the forked child: become the client's `drawlab` process and run it; never returns.

    ``added_env``: what the runner's imports set in its environment (``setdefault``), set
    again here as the same imports would in a fresh process. ``go``: a pipe that says
    whether the client took the run (one byte) or gave up waiting (closed: end unstarted).
    """
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        if os.read(go, 1) != b"1":
            os._exit(0)
        os.close(go)
        os.setpgid(0, 0)  # a group of its own: stopping the runner's group leaves the run to stop itself
        for fd in keep:
            with contextlib.suppress(OSError):
                os.close(fd)
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update({**added_env, **request["env"]})
        os.environ[CHILD_ENV] = "1"
        _become(request)
        encoding = request.get("encoding") or "utf-8"
        sys.stdin = open(0, encoding=encoding, closefd=False)
        sys.stdout = open(1, "w", encoding=encoding, buffering=1 if os.isatty(1) else -1, closefd=False)
        sys.stderr = open(2, "w", encoding=encoding, buffering=1, closefd=False, errors="backslashreplace")
        sys.argv = [request.get("argv0") or "drawlab", *request["argv"]]
        try:
            entry()
            code = 0
        except SystemExit as done:
            code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
            if not isinstance(done.code, (int, type(None))):
                print(done.code, file=sys.stderr)
    except BaseException:  # a bug: its traceback on the user's terminal, as a plain run would
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):  # what the interpreter's exit would have done
            from pipeline.store.db import close_all_engines

            close_all_engines()
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _become(request: dict) -> None:
    """The per-process state a fresh process would have taken from the client's shell."""
    import time

    time.tzset()  # TZ as the client has it
    process = request.get("process") or {}
    if "umask" in process:
        os.umask(process["umask"])
    if "nice" in process:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, process["nice"])
    if process.get("cpus") and hasattr(os, "sched_setaffinity"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, process["cpus"])
    if request.get("orig_argv"):
        sys.orig_argv = list(request["orig_argv"])
    _main_module(request.get("main_file"))
    if "numpy.random" in sys.modules:  # NumPy's global generator: seeded afresh, as at its import
        sys.modules["numpy.random"].seed()


def _unbecomable(process: dict) -> str | None:
    """Why a child of this runner could not take on the client's ``process`` state, or None."""
    if process.get("nice", 0) < os.getpriority(os.PRIO_PROCESS, 0):
        return "a higher priority (a lower nice value) than the runner's"
    if process.get("cpus") and hasattr(os, "sched_getaffinity") and \
            not set(process["cpus"]) <= os.sched_getaffinity(0):
        return "CPUs the runner may not use"
    return None


def serve(home: Path, api_url: str, *, key: str, stamp: str, boot_path: list[str],
          preload: Callable[[], None], entry: Callable[[], None]) -> None:
    """The runner's loop (blocks until SIGTERM): ``preload`` once, then accept a run, fork it as
    ``entry`` (the `drawlab` console script), report its exit.

    ``key`` and ``stamp``: ``code_key()`` and ``code_stamp()`` as they were before this
    process imported anything of drawlab; ``boot_path``: ``sys.path`` as it was then (the
    console script's, see ``pipeline.run.localserver.start_runner``).
    """
    import gc
    import time

    launch_env = dict(os.environ)
    identity = interpreter(launch_env, boot_path)
    preload()
    if code_key() != key or code_stamp() != stamp:  # what was imported may not be what the key says
        print("drawlab's files changed while the runner imported them: not serving", flush=True)
        sys.exit(EXIT_CHANGED_WHILE_IMPORTING)
    added_env = {k: v for k, v in os.environ.items() if k not in launch_env}
    gc.collect()
    gc.freeze()  # the imported modules' objects: never collected, so children keep sharing their pages
    path = home / SOCKET_FILE
    path.unlink(missing_ok=True)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    umask = os.umask(0o177)
    try:
        listener.bind(str(path))  # the user's own runs only: the socket is 0600 from the start
    finally:
        os.umask(umask)
    listener.listen(16)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    os.set_blocking(wake_r, False)
    signal.set_wakeup_fd(wake_w)
    stopping = []
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # its own session anyway
    from pipeline.core.tempfiles import write_atomic

    state = {"pid": os.getpid(), "key": key, "api_url": api_url, "prefect_env": prefect_env(launch_env),
             "interpreter": identity}
    write_atomic(home / STATE_FILE, json.dumps(state, indent=1) + "\n")
    prctl = libc_prctl()
    selector = selectors.DefaultSelector()
    selector.register(listener, selectors.EVENT_READ, "accept")
    selector.register(wake_r, selectors.EVENT_READ, "wake")
    children: dict[int, socket.socket] = {}
    print(f"warm runner {os.getpid()} serving on {path}", flush=True)
    deadline = None
    while True:
        if stopping and deadline is None:  # stop accepting; the running children record their stop
            deadline = time.monotonic() + STOP_WAIT_S
            selector.unregister(listener)
            listener.close()
            path.unlink(missing_ok=True)
            for pid in children:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGINT)
        if stopping and (not children or time.monotonic() > deadline):
            break
        for sel_key, _ in selector.select(timeout=0.5 if stopping else None):
            if sel_key.data == "wake":
                with contextlib.suppress(BlockingIOError):
                    os.read(wake_r, 512)
            elif sel_key.data == "accept":
                _accept(listener, selector, children, {listener.fileno(), wake_r, wake_w}, added_env, entry, state,
                        prctl)
            else:  # a client's connection: readable only when it went away
                pid = sel_key.data
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGINT)
                selector.unregister(sel_key.fileobj)
        _reap(children, selector)
    with contextlib.suppress(OSError):
        (home / STATE_FILE).unlink()


def refusal(state: dict, request: dict) -> str | None:
    """Why this runner must not serve ``request`` (then it forks nothing), or None."""
    if code_key() != state["key"]:  # the files as they are now, against those it imported
        return "drawlab's code changed since the runner started"
    return mismatch(state, request.get("env") or {}, request.get("interpreter") or {}) \
        or _unbecomable(request.get("process") or {})


def _accept(listener: socket.socket, selector: selectors.BaseSelector, children: dict[int, socket.socket],
            own_fds: set[int], added_env: dict[str, str], entry: Callable[[], None], state: dict,
            prctl: Callable[..., int] | None) -> None:
    conn, _ = listener.accept()
    fds: list[int] = []
    try:
        conn.settimeout(CONNECT_TIMEOUT_S)
        request, fds = recv(conn, with_fds=True)
        if len(fds) != 3:
            raise ValueError("expected the client's stdin, stdout and stderr")
        if reason := refusal(state, request):  # nothing forked: the client runs in its own process
            print(f"not serving a run: {reason}", flush=True)
            send(conn, {"refused": reason})
    except (OSError, ValueError, ConnectionError) as exc:
        print(f"refused a request: {exc}", flush=True)
        reason = str(exc)
    if reason:
        conn.close()
        for fd in fds:
            os.close(fd)
        return
    go_r, go_w = os.pipe()
    runner = os.getpid()
    pid = os.fork()
    if pid == 0:
        die_with_parent(runner, prctl)
        os.close(go_w)
        keep = own_fds | {conn.fileno()} | {c.fileno() for c in children.values()}
        _child(request, fds, keep, added_env, go_r, entry)
    os.close(go_r)
    for fd in fds:
        os.close(fd)
    try:  # the client may have given up meanwhile and started the run itself
        send(conn, {"pid": pid})
        recv(conn)
        os.write(go_w, b"1")
    except (OSError, ValueError, ConnectionError):
        print(f"client gone before its run {pid} started: not run", flush=True)
    finally:
        os.close(go_w)  # unstarted, the child reads nothing and ends
    conn.settimeout(None)
    children[pid] = conn
    selector.register(conn, selectors.EVENT_READ, pid)


def _reap(children: dict[int, socket.socket], selector: selectors.BaseSelector) -> None:
    while children:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        conn = children.pop(pid, None)
        if conn is None:
            continue
        code = os.waitstatus_to_exitcode(status)
        with contextlib.suppress(OSError):
            send(conn, {"exit": code if code >= 0 else 128 - code})
        with contextlib.suppress(KeyError, ValueError):
            selector.unregister(conn)
        conn.close()
