"""A warm local Prefect server for `drawlab run`: `drawlab server start|stop|status`.

Without one, every `drawlab run` that has work starts a temporary Prefect server and
stops it at the end, which costs seconds per run. On a lab workstation that runs drawlab
many times a day, `drawlab server start` keeps one running in the background instead:
bound to 127.0.0.1, in a session of its own (a Ctrl-C in the terminal does not reach it),
with its state (Prefect's database, ``server.json``, ``server.log``) under the user's
data folder. `drawlab run` uses it when it answers; when it is gone, the temporary server
is the fallback, never an error. Beside it runs the warm runner (``pipeline.run.warm``),
which spares each run its seconds of imports. No Prefect import here: the server and the
runner are subprocesses.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import asdict, dataclass
from pathlib import Path

from pipeline.core.tempfiles import process_alive, write_atomic

HOME_ENV = "DRAWLAB_SERVER_HOME"
HOST = "127.0.0.1"
DEFAULT_PORT = 4200
START_TIMEOUT_S = 120.0  # a first start migrates Prefect's database: slow on a busy machine
STOP_TIMEOUT_S = 15.0
STATE_FILE = "server.json"
LOG_FILE = "server.log"


def home() -> Path:
    """Where the server keeps its state: $DRAWLAB_SERVER_HOME, else
    $XDG_DATA_HOME/drawlab/server, else ~/.local/share/drawlab/server."""
    if os.environ.get(HOME_ENV):
        return Path(os.environ[HOME_ENV])
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "drawlab" / "server"


@dataclass(frozen=True)
class ServerState:
    pid: int
    port: int
    api_url: str
    prefect_version: str
    python: str
    started_at: float  # s since the epoch

    def describe(self) -> str:
        ui = self.api_url.removesuffix("/api")
        return f"Prefect server {self.prefect_version} up at {ui} (pid {self.pid}; state in {home()})"


class ServerError(RuntimeError):
    """The server could not be started or stopped; the message says why in one line."""


def _prefect_version() -> str:
    from importlib.metadata import version

    return version("prefect")


def healthy(api_url: str, timeout_s: float = 1.0) -> bool:
    """Whether the Prefect API at ``api_url`` answers its health check."""
    try:
        with urllib.request.urlopen(f"{api_url}/health", timeout=timeout_s) as response:
            return response.status == 200
    except (OSError, urllib.error.URLError, ValueError):
        return False


def _is_process_of(pid: int, *words: bytes) -> bool:
    """Whether ``pid`` is alive and (where /proc tells) its command line still holds every
    one of ``words``: not a process that got the number after a reboot."""
    if not process_alive(pid):
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return not Path("/proc/self").exists()  # no /proc: the pid alone
    return all(w in cmdline for w in words)


def _is_server_process(pid: int) -> bool:
    return _is_process_of(pid, b"prefect", b"server")


def read_state() -> ServerState | None:
    """The recorded server, when its process is still alive (a stale record is removed)."""
    path = home() / STATE_FILE
    try:
        state = ServerState(**json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError):
        return None
    if not _is_server_process(state.pid):
        path.unlink(missing_ok=True)
        return None
    return state


def running_api_url() -> str | None:
    """The warm server's API URL when it is up, answers and runs this drawlab's Prefect."""
    state = read_state()
    if state is None or state.prefect_version != _prefect_version():
        return None
    return state.api_url if healthy(state.api_url) else None


def _free_port(preferred: int) -> int:
    for port in (preferred, 0):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((HOST, port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise ServerError(f"no free TCP port on {HOST}")


def start(port: int | None = None, timeout_s: float = START_TIMEOUT_S) -> tuple[ServerState, bool]:
    """Start the server unless it is up, and the warm runner beside it (``pipeline.run.warm``)
    unless one of this code is up; (the server's state, whether it was started now)."""
    state = read_state()
    if state is not None:
        start_runner(state.api_url)
        return state, False
    folder = home()
    folder.mkdir(parents=True, exist_ok=True)
    port = _free_port(port or DEFAULT_PORT)
    env = {**os.environ, "PREFECT_HOME": str(folder / "prefect"), "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    env.pop("PREFECT_API_URL", None)  # the server must not report to another one
    log_path = folder / LOG_FILE
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "prefect", "server", "start", "--host", HOST, "--port", str(port)],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=folder,
            start_new_session=True,  # own session: a Ctrl-C to the terminal does not reach it
        )
    api_url = f"http://{HOST}:{port}/api"
    deadline = time.monotonic() + timeout_s
    while not healthy(api_url, timeout_s=1.0):
        if proc.poll() is not None:
            raise ServerError(f"the Prefect server exited ({proc.returncode}) while starting; see {log_path}")
        if time.monotonic() > deadline:
            _stop_pid(proc.pid)
            raise ServerError(f"the Prefect server did not answer within {timeout_s:g} s; see {log_path}")
        time.sleep(0.25)
    state = ServerState(pid=proc.pid, port=port, api_url=api_url, prefect_version=_prefect_version(),
                        python=sys.executable, started_at=time.time())
    write_atomic(folder / STATE_FILE, json.dumps(asdict(state), indent=1) + "\n")
    start_runner(api_url)
    return state, True


RUNNER_START_TIMEOUT_S = 60.0  # its imports: seconds on a busy machine


def runner_record() -> tuple[int, bool] | None:
    """(pid, whether it serves this very code) of the warm runner when it is up, else None
    (a stale record is removed)."""
    from pipeline.run.warm import protocol as warmrun

    try:
        state = json.loads((home() / warmrun.STATE_FILE).read_text(encoding="utf-8"))
        pid = int(state["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not _is_process_of(pid, warmrun.RUNNER_MODULE.encode()):
        (home() / warmrun.STATE_FILE).unlink(missing_ok=True)
        return None
    return pid, state.get("key") == warmrun.code_key()


def runner_pid() -> int | None:
    """The warm runner's pid when it is up and serves this code, else None."""
    record = runner_record()
    return record[0] if record and record[1] else None


def _console_script_dir() -> str:
    """The first entry of ``sys.path`` in a `drawlab` console script: its folder, symbolic links
    resolved (this process's script when it is one, else the one pip installs beside Python)."""
    import sysconfig

    script = sys.argv[0] if Path(sys.argv[0]).name == "drawlab" else \
        os.path.join(sysconfig.get_path("scripts"), "drawlab")
    return os.path.dirname(os.path.realpath(script))


def start_runner(api_url: str, timeout_s: float = RUNNER_START_TIMEOUT_S) -> int | None:
    """Start the warm runner unless one of this code is up (one of older code is stopped
    first); its pid, or None when it did not come up (then runs are simply not warm).

    The code key is taken here, before the runner process exists: what it then imports is
    at least as new, and it checks after its imports that the files are still those (else it
    exits, and is started again, up to three times)."""
    from pipeline.run.warm import protocol as warmrun

    if (pid := runner_pid()) is not None:
        return pid
    stop_runner()
    folder = home()
    env = {k: v for k, v in os.environ.items() if k not in (warmrun.CHILD_ENV, "PREFECT_API_URL")}
    env = {**warmrun.RUN_PREFECT_ENV, **env, "PREFECT_API_URL": api_url}
    deadline = time.monotonic() + timeout_s
    for _attempt in range(3):
        key, stamp = warmrun.code_key(), warmrun.code_stamp()
        with open(folder / LOG_FILE, "ab") as log:
            proc = subprocess.Popen([sys.executable, "-c", warmrun.RUNNER_BOOT, _console_script_dir(), str(folder),
                                     api_url, key, stamp], stdin=subprocess.DEVNULL, stdout=log,
                                    stderr=subprocess.STDOUT, env=env, start_new_session=True)
        while time.monotonic() < deadline and proc.poll() is None:
            if runner_pid() == proc.pid:
                return proc.pid
            time.sleep(0.1)
        if proc.poll() is None:
            _stop_pid(proc.pid)
        if proc.returncode != warmrun.EXIT_CHANGED_WHILE_IMPORTING:
            break
    return None


def stop_runner() -> None:
    """Stop the warm runner, if any (its running children are told to stop and record it)."""
    from pipeline.run.warm import protocol as warmrun

    record = runner_record()
    if record is None:
        return
    _stop_pid(record[0], timeout_s=warmrun.STOP_WAIT_S + 5.0)
    (home() / warmrun.STATE_FILE).unlink(missing_ok=True)
    (home() / warmrun.SOCKET_FILE).unlink(missing_ok=True)


def _stop_pid(pid: int, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM the server's process group (uvicorn and its children), SIGKILL if it lingers."""
    for sig, wait_s in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, sig)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)  # reap it when it is our own child
            if not process_alive(pid):
                return
            time.sleep(0.1)
    raise ServerError(f"the Prefect server (pid {pid}) did not stop")


def stop() -> ServerState | None:
    """Stop the recorded server; the state it had, None when none was running."""
    stop_runner()
    state = read_state()
    if state is None:
        return None
    _stop_pid(state.pid)
    (home() / STATE_FILE).unlink(missing_ok=True)
    return state
