"""The warm runner beside the warm Prefect server: `drawlab run` without seconds of imports.

A run that has work spends seconds importing Prefect, SciPy, xarray/netCDF4 and
matplotlib before and inside its tasks. `drawlab server start` therefore also starts a
*runner* (the process ``pipeline.cli.warm``): it imports all of that once and then
``serve``s on a Unix socket in the server's home. For each client
(``pipeline.run.warm.client``) it forks a child that becomes that `drawlab` process
(``entry``, the CLI's), already warm, and reports the child's exit status back. A client
that goes away stops its child with SIGINT, as a Ctrl-C would. The runner starts no
thread of its own before it forks (its loop is ``selectors`` on the main thread).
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
    SOCKET_FILE,
    STATE_FILE,
    STOP_WAIT_S,
    code_key,
    prefect_env,
    recv,
    send,
)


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
        encoding = request.get("encoding") or "utf-8"
        sys.stdin = open(0, encoding=encoding, closefd=False)
        sys.stdout = open(1, "w", encoding=encoding, buffering=1 if os.isatty(1) else -1, closefd=False)
        sys.stderr = open(2, "w", encoding=encoding, buffering=1, closefd=False, errors="backslashreplace")
        sys.argv = ["drawlab", *request["argv"]]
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


def serve(home: Path, api_url: str, *, preload: Callable[[], None], entry: Callable[[], None]) -> None:
    """The runner's loop (blocks until SIGTERM): ``preload`` once, then accept a run, fork it as
    ``entry`` (the `drawlab` console script), report its exit."""
    import gc
    import time

    launch_env = dict(os.environ)
    preload()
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

    write_atomic(home / STATE_FILE, json.dumps({"pid": os.getpid(), "key": code_key(), "api_url": api_url,
                                                "prefect_env": prefect_env(launch_env)}, indent=1) + "\n")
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
        for key, _ in selector.select(timeout=0.5 if stopping else None):
            if key.data == "wake":
                with contextlib.suppress(BlockingIOError):
                    os.read(wake_r, 512)
            elif key.data == "accept":
                _accept(listener, selector, children, {listener.fileno(), wake_r, wake_w}, added_env, entry)
            else:  # a client's connection: readable only when it went away
                pid = key.data
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGINT)
                selector.unregister(key.fileobj)
        _reap(children, selector)
    with contextlib.suppress(OSError):
        (home / STATE_FILE).unlink()


def _accept(listener: socket.socket, selector: selectors.BaseSelector, children: dict[int, socket.socket],
            own_fds: set[int], added_env: dict[str, str], entry: Callable[[], None]) -> None:
    conn, _ = listener.accept()
    try:
        conn.settimeout(CONNECT_TIMEOUT_S)
        request, fds = recv(conn, with_fds=True)
        if len(fds) != 3:
            raise ValueError("expected the client's stdin, stdout and stderr")
    except (OSError, ValueError, ConnectionError) as exc:
        print(f"refused a request: {exc}", flush=True)
        conn.close()
        return
    go_r, go_w = os.pipe()
    pid = os.fork()
    if pid == 0:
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
