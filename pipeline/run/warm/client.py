"""The client side of the warm runner: `drawlab run` handing itself to a warm process.

``delegate`` hands the runner this process's arguments, working folder, environment and
terminal (stdin, stdout, stderr as file descriptors), then waits for the run's exit status
while forwarding Ctrl-C (SIGINT), SIGTERM and SIGHUP to it. It is used only when the
runner is certainly equivalent to a fresh process (``pipeline.run.warm.protocol.code_key``,
the same Prefect settings); otherwise, or when the runner does not answer, it returns None
and the run goes on in this process. Standard library only: it runs before anything else.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sys
from pathlib import Path

from pipeline.run.warm.protocol import (
    CHILD_ENV,
    CONNECT_TIMEOUT_S,
    DISABLE_ENV,
    NOT_DELEGATED,
    RUN_PREFECT_ENV,
    SOCKET_FILE,
    STATE_FILE,
    code_key,
    prefect_env,
    recv,
    send,
)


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
        send(sock, {"argv": argv, "cwd": os.getcwd(), "env": env, "encoding": encoding}, [0, 1, 2])
        started, _ = recv(sock)
        send(sock, {"go": True})  # without it the child ends unstarted: never a run twice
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
                done, _ = recv(sock)
                return int(done["exit"])
            except InterruptedError:
                continue
    except (OSError, ValueError, ConnectionError):
        print(f"error: the warm runner lost run process {child} (see {home / 'server.log'})", file=sys.stderr)
        return 1
    finally:
        sock.close()
