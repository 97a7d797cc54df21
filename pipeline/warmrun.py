"""A warm drawlab beside the warm Prefect server: `drawlab run` without seconds of imports.

A run that has work spends seconds importing Prefect, SciPy, xarray/netCDF4 and
matplotlib before and inside its tasks. `drawlab server start` therefore also starts a
*runner*: a process that imports all of that once and then waits on a Unix socket in the
server's home. `drawlab run` (``delegate``) hands it its arguments, working folder,
environment and its terminal (stdin, stdout, stderr, passed as file descriptors); the
runner forks a child that is that run, already warm, and reports the child's exit status
back. The client forwards Ctrl-C (SIGINT) and SIGTERM to the child, so stopping works as
in a plain run; a client that goes away stops its child the same way.

The runner is used only when it is certainly equivalent to a fresh process: the same
Python and import path, the same drawlab code (a digest of every source file and
template, so an edited checkout is never served stale code) and the same Prefect settings
in the environment. Otherwise, or when it does not answer, `drawlab run` runs in its own
process as before, never an error. The runner starts no thread before it forks (its
loop is ``selectors`` on the main thread), so each child is a clean copy.
No Prefect import here (``pipeline.flows`` imports it in the runner): the client side must
stay cheap.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import selectors
import signal
import socket
import struct
import sys
from pathlib import Path

SOCKET_FILE = "runner.sock"
STATE_FILE = "runner.json"
CHILD_ENV = "DRAWLAB_WARM_RUNNER_CHILD"  # set in a child: the run says it is warm
DISABLE_ENV = "DRAWLAB_NO_WARM_RUNNER"  # any non-empty value: never delegate
#: the Prefect settings a run itself sets when not verbose (``cli.run``): the runner has them set
RUN_PREFECT_ENV = {"PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "WARNING"}
#: ``drawlab run`` options that need a process of their own (Prefect's console logging is
#: configured at import; --plan is meant to import nothing; Dask starts its own workers)
NOT_DELEGATED = ("--verbose", "-v", "--plan", "--dask", "--help")
CONNECT_TIMEOUT_S = 2.0
STOP_WAIT_S = 10.0  # runner stopping: how long its running children get to record their stop
_PACKAGES = ("pipeline", "models", "migrations")


def code_key() -> str:
    """Python, the state of its installed packages, and drawlab's every source and template
    file (where they are and a digest of their contents)."""
    import sysconfig

    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    with contextlib.suppress(OSError):  # an install or removal changes the folder's mtime
        digest.update(str(os.stat(sysconfig.get_paths()["purelib"]).st_mtime_ns).encode())
    digest.update(f"{os.path.realpath(sys.executable)}\0{sys.prefix}\0{root}\0".encode())
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.suffix in (".py", ".j2", ".css", ".toml") and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(root)).encode() + b"\0")
                digest.update(path.read_bytes())
    return digest.hexdigest()


def prefect_env(env: dict[str, str]) -> dict[str, str]:
    """The Prefect settings an environment gives a run (the API URL left out: compared apart)."""
    return {k: v for k, v in env.items() if k.startswith("PREFECT_") and k != "PREFECT_API_URL"}


# --- framing: a 4-byte length, then JSON ------------------------------------------------


def _send(sock: socket.socket, message: dict, fds: list[int] | None = None) -> None:
    data = json.dumps(message).encode()
    frame = struct.pack("!I", len(data)) + data
    if fds:
        socket.send_fds(sock, [frame], fds)
    else:
        sock.sendall(frame)


def _recv_exactly(sock: socket.socket, n: int, first: bytes = b"") -> bytes:
    data = first
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("the other side closed the connection")
        data += chunk
    return data


def _recv(sock: socket.socket, with_fds: bool = False) -> tuple[dict, list[int]]:
    fds: list[int] = []
    if with_fds:
        first, fds, _flags, _addr = socket.recv_fds(sock, 65536, 3)
        if not first:
            raise ConnectionError("the other side closed the connection")
    else:
        first = b""
    head = _recv_exactly(sock, 4, first[:4])
    (length,) = struct.unpack("!I", head)
    body = _recv_exactly(sock, length, first[4:])
    return json.loads(body), fds


# --- the client: `drawlab run` ------------------------------------------------------------


def _usable_state(home: Path, env: dict[str, str]) -> dict | None:
    """The runner's record when it may serve this run, else None."""
    try:
        state = json.loads((home / STATE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(state, dict) or state.get("key") != code_key():
        return None
    if env.get("PREFECT_API_URL") not in (None, "", state.get("api_url")):
        return None  # a server of the user's own: the run reports there, from a process of its own
    mine = {**RUN_PREFECT_ENV, **prefect_env(env)}  # the run's own setdefault: the user's value wins
    return state if mine == state.get("prefect_env") else None


def delegate(argv: list[str], home: Path) -> int | None:
    """Run ``drawlab`` with ``argv`` in the warm runner under ``home``; its exit status, or
    None when the runner cannot serve it (then nothing was started)."""
    env = dict(os.environ)
    if env.get(DISABLE_ENV) or env.get(CHILD_ENV) or any(a in NOT_DELEGATED for a in argv):
        return None
    state = _usable_state(home, env)
    if state is None:
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(CONNECT_TIMEOUT_S)
        sock.connect(str(home / SOCKET_FILE))
        encoding = getattr(sys.stdout, "encoding", None) or "utf-8"
        _send(sock, {"argv": argv, "cwd": os.getcwd(), "env": env, "encoding": encoding}, [0, 1, 2])
        started, _ = _recv(sock)
        _send(sock, {"go": True})  # without it the child ends unstarted: never a run twice
    except (OSError, ValueError, ConnectionError):
        sock.close()
        return None  # not started: the run goes on in this process
    child = int(started["pid"])

    def forward(signum, _frame) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(child, signum)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, forward)
    sock.settimeout(None)
    try:
        while True:
            try:
                done, _ = _recv(sock)
                return int(done["exit"])
            except InterruptedError:
                continue
    except (OSError, ValueError, ConnectionError):
        print(f"error: the warm runner lost run process {child} (see {home / 'server.log'})", file=sys.stderr)
        return 1
    finally:
        sock.close()


# --- the runner ---------------------------------------------------------------------------


def preload() -> None:
    """Import what a run imports, once (before any fork), in a run's order: ``pipeline.flows``
    first, as it sets Prefect's environment before Prefect is imported."""
    import pipeline.cli  # noqa: F401
    import pipeline.flows

    pipeline.flows.import_engines()
    import alembic.command  # noqa: F401
    import pipeline.analysis  # noqa: F401
    import pipeline.figures  # noqa: F401
    import pipeline.gridstore  # noqa: F401
    import pipeline.report.render  # noqa: F401


def _child(request: dict, fds: list[int], keep: set[int], added_env: dict[str, str], go: int) -> None:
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
        from pipeline.cli import entry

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
            from pipeline.db import close_all_engines

            close_all_engines()
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def serve(home: Path, api_url: str) -> None:
    """The runner's loop (blocks until SIGTERM): accept a run, fork it, report its exit."""
    import time

    import gc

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
    from pipeline.tempfiles import write_atomic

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
                _accept(listener, selector, children, {listener.fileno(), wake_r, wake_w}, added_env)
            else:  # a client's connection: readable only when it went away
                pid = key.data
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGINT)
                selector.unregister(key.fileobj)
        _reap(children, selector)
    with contextlib.suppress(OSError):
        (home / STATE_FILE).unlink()


def _accept(listener: socket.socket, selector: selectors.BaseSelector, children: dict[int, socket.socket],
            own_fds: set[int], added_env: dict[str, str]) -> None:
    conn, _ = listener.accept()
    try:
        conn.settimeout(CONNECT_TIMEOUT_S)
        request, fds = _recv(conn, with_fds=True)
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
        _child(request, fds, own_fds | {conn.fileno()} | {c.fileno() for c in children.values()}, added_env, go_r)
    os.close(go_r)
    for fd in fds:
        os.close(fd)
    try:  # the client may have given up meanwhile and started the run itself
        _send(conn, {"pid": pid})
        _recv(conn)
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
            _send(conn, {"exit": code if code >= 0 else 128 - code})
        with contextlib.suppress(KeyError, ValueError):
            selector.unregister(conn)
        conn.close()


if __name__ == "__main__":  # started by `drawlab server start` (pipeline.localserver)
    serve(Path(sys.argv[1]), sys.argv[2])
