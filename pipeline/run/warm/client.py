"""The client side of the warm runner: `drawlab run` handing itself to a warm process.

``delegate`` hands the runner this process's arguments, working folder, environment,
terminal (stdin, stdout, stderr as file descriptors) and what its interpreter took as it
started (``pipeline.run.warm.protocol.interpreter``), then waits for the run's exit status.
Meanwhile it passes on what the terminal and the user send it: Ctrl-C (SIGINT), Ctrl-\\
(SIGQUIT), a resize (SIGWINCH) and a hangup (SIGHUP) to the run's process group, SIGTERM
to the run; Ctrl-Z (SIGTSTP) stops the run's group and then this process, and SIGCONT
(``fg``, ``bg``) continues them. When the runner dies the run dies with it, and this
process says so and exits 1. It is used only when the runner is certainly equivalent to a
fresh process (``pipeline.run.warm.protocol.mismatch``, the runner checking again);
otherwise, or when the runner does not answer, it returns None and the run goes on in this
process. Standard library only: it runs before anything else.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import sys
from pathlib import Path

from pipeline.run.warm.protocol import (
    CHILD_ENV,
    CONNECT_TIMEOUT_S,
    DISABLE_ENV,
    NOT_DELEGATED,
    SOCKET_FILE,
    STATE_FILE,
    code_key,
    interpreter,
    mismatch,
    recv,
    send,
)

GONE_WAIT_S = 10.0  # the runner died: how long to wait for its run to be gone too
_TO_GROUP = (signal.SIGINT, signal.SIGQUIT, signal.SIGHUP, signal.SIGWINCH)  # what a terminal sends its job


def _usable_state(home: Path, env: dict[str, str], identity: dict) -> dict | None:
    """The runner's record when it may serve this run, else None."""
    try:
        state = json.loads((home / STATE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(state, dict) or state.get("key") != code_key():
        return None
    return None if mismatch(state, env, identity) else state


def _process() -> dict:
    """This process's state that a forked child takes on (``pipeline.run.warm.runner``)."""
    umask = os.umask(0)
    os.umask(umask)
    process = {"umask": umask, "nice": os.getpriority(os.PRIO_PROCESS, 0)}
    if hasattr(os, "sched_getaffinity"):
        process["cpus"] = sorted(os.sched_getaffinity(0))
    return process


def delegate(argv: list[str], home: Path) -> int | None:
    """Run ``drawlab`` with ``argv`` in the warm runner under ``home``; its exit status, or
    None when the runner cannot serve it (then nothing was started)."""
    env = dict(os.environ)
    if env.get(DISABLE_ENV) or env.get(CHILD_ENV) or any(a in NOT_DELEGATED for a in argv):
        return None
    identity = interpreter(env)
    if _usable_state(home, env, identity) is None:
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(CONNECT_TIMEOUT_S)
        sock.connect(str(home / SOCKET_FILE))
        encoding = getattr(sys.stdout, "encoding", None) or "utf-8"
        main = sys.modules.get("__main__")
        send(sock, {"argv": argv, "cwd": os.getcwd(), "env": env, "encoding": encoding, "interpreter": identity,
                    "process": _process(), "argv0": sys.argv[0], "orig_argv": list(sys.orig_argv),
                    "main_file": getattr(main, "__file__", None)}, [0, 1, 2])
        started, _ = recv(sock)
        if "pid" not in started:  # refused (its reason is in the runner's log): nothing was forked
            sock.close()
            return None
        child = int(started["pid"])
        send(sock, {"go": True})  # without it the child ends unstarted: never a run twice
    except (OSError, ValueError, ConnectionError):
        sock.close()
        return None  # not started: the run goes on in this process
    pidfd = None
    with contextlib.suppress(OSError, AttributeError):
        pidfd = os.pidfd_open(child)  # names this very process even once its pid is reused
    try:
        return _wait(sock, child, pidfd, home)
    finally:
        sock.close()
        if pidfd is not None:
            os.close(pidfd)


def _wait(sock: socket.socket, child: int, pidfd: int | None, home: Path) -> int:
    """Pass signals on to run ``child`` until the runner reports its exit status."""

    def to_run(signum: int) -> None:
        with contextlib.suppress(OSError):
            if pidfd is not None:
                signal.pidfd_send_signal(pidfd, signum)
            else:
                os.kill(child, signum)

    def to_group(signum: int) -> None:
        try:
            os.killpg(child, signum)  # the run and the workers it started, as a terminal signals a job
        except OSError:
            to_run(signum)  # its group not made yet

    def forward(signum, _frame) -> None:
        (to_group if signum in _TO_GROUP else to_run)(signum)

    def stop(_signum, _frame) -> None:  # Ctrl-Z: the run's group stops, then this process, as one job
        to_group(signal.SIGTSTP)
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGCONT})  # held, so it says it came
        signal.signal(signal.SIGTSTP, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTSTP)  # stopped here until SIGCONT
        continued = signal.SIGCONT in signal.sigpending()
        signal.signal(signal.SIGTSTP, stop)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGCONT})  # ``resume`` runs now
        if not continued:  # this process was not stopped (the kernel drops it in an orphaned group): nor is its run
            to_group(signal.SIGCONT)

    def resume(_signum, _frame) -> None:
        to_group(signal.SIGCONT)

    for sig in (*_TO_GROUP, signal.SIGTERM):
        signal.signal(sig, forward)
    signal.signal(signal.SIGTSTP, stop)
    signal.signal(signal.SIGCONT, resume)
    sock.settimeout(None)
    try:
        while True:
            try:
                done, _ = recv(sock)
                return int(done["exit"])
            except InterruptedError:
                continue
    except (OSError, ValueError, ConnectionError):
        pass
    # the runner is gone before it reported: its run dies with it (PR_SET_PDEATHSIG), and surely now
    to_run(signal.SIGKILL)
    if pidfd is not None:
        with contextlib.suppress(OSError):
            select.select([pidfd], [], [], GONE_WAIT_S)  # readable once the process has ended
    print(f"error: the warm runner stopped before its run (process {child}) ended, and the run was killed with it; "
          f"the next drawlab run records it interrupted (see {home / 'server.log'})", file=sys.stderr)
    return 1
