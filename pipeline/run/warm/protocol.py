"""What `drawlab run` and the warm runner agree on: where they meet, the framing, and what
must be the same for a run forked by the runner to be the run a fresh process would be.

A message is a 4-byte length, then JSON; the client's first message carries its stdin,
stdout and stderr as file descriptors. The runner answers ``{"pid": ...}`` (forked, waiting
for the client's go) or ``{"refused": reason}`` (nothing forked: the client runs in its own
process). No Prefect and nothing heavy here: the client side (``pipeline.run.warm.client``)
must stay cheap.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import struct
import sys
from collections.abc import Iterator
from pathlib import Path

from pipeline.core.provenance import SOURCE_ROOT

SOCKET_FILE = "runner.sock"
STATE_FILE = "runner.json"
CHILD_ENV = "DRAWLAB_WARM_RUNNER_CHILD"  # set in a child: the run says it is warm
DISABLE_ENV = "DRAWLAB_NO_WARM_RUNNER"  # any non-empty value: never delegate
#: the Prefect settings a run itself sets when not verbose (``pipeline.run.launch``): the runner has them set
RUN_PREFECT_ENV = {"PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "WARNING"}
#: ``drawlab run`` options that need a process of their own (Prefect's console logging is
#: configured at import; --plan is meant to import nothing; Dask starts its own workers)
NOT_DELEGATED = ("--verbose", "-v", "--plan", "--dask", "--help")
CONNECT_TIMEOUT_S = 2.0
STOP_WAIT_S = 10.0  # runner stopping: how long its running children get to record their stop
#: The runner process's module: it runs the CLI in each fork, so it lives with the CLI
#: (``pipeline.cli.warm``); named here, never imported.
RUNNER_MODULE = "pipeline.cli.warm"
#: How the runner process is started (``python -c RUNNER_BOOT SCRIPT_DIR HOME API_URL KEY STAMP``):
#: ``sys.path`` made the `drawlab` console script's (its first entry the script's folder, as
#: the interpreter puts it there for a script) before anything is imported, and kept as it
#: was then, for the comparison with each client's.
RUNNER_BOOT = ("import sys; first = sys.argv.pop(1)\n"
               "if not sys.flags.safe_path: sys.path[0] = first\n"
               "import runpy; runpy.run_module(%r, run_name='__main__', alter_sys=True, "
               "init_globals={'BOOT_SYS_PATH': list(sys.path)})" % RUNNER_MODULE)
#: The runner's exit status when drawlab's files changed while it imported them (it serves
#: nothing then; ``pipeline.run.localserver.start_runner`` starts it again).
EXIT_CHANGED_WHILE_IMPORTING = 75
_PACKAGES = ("pipeline", "models", "migrations")
_SUFFIXES = (".py", ".j2", ".css", ".toml")
#: Environment variables read when Python starts (``PYTHON*``; the locale, which fixes the
#: interpreter's encodings) or when the runner's preloaded libraries are imported (OpenBLAS'
#: and OpenMP's thread counts, matplotlib's and Arrow's settings, the folders holding their
#: configuration): a fork keeps the runner's reading of them, so a run is delegated only when
#: the client's are the same. ``PREFECT_*`` are compared apart (``prefect_env``); ``TZ`` is
#: read again in the child (``time.tzset``); every other variable is simply the child's.
STARTUP_ENV_PREFIXES = ("PYTHON", "LC_", "OMP_", "OPENBLAS_", "GOTO_", "MKL_", "BLIS_", "NUMEXPR_", "NUMPY_",
                        "MPL", "ARROW_", "MALLOC_", "SQLALCHEMY_")
STARTUP_ENV_NAMES = ("LANG", "LANGUAGE", "HOME", "XDG_CONFIG_HOME", "XDG_CACHE_HOME", "LD_PRELOAD",
                     "LD_LIBRARY_PATH")


def _sources(root: Path) -> Iterator[Path]:
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.suffix in _SUFFIXES and "__pycache__" not in path.parts:
                yield path


def code_key() -> str:
    """Python, the state of its installed packages, and drawlab's every source and template
    file (where they are and a digest of their contents)."""
    import sysconfig

    root = SOURCE_ROOT
    digest = hashlib.sha256()
    with contextlib.suppress(OSError):  # an install or removal changes the folder's mtime
        digest.update(str(os.stat(sysconfig.get_paths()["purelib"]).st_mtime_ns).encode())
    digest.update(f"{os.path.realpath(sys.executable)}\0{sys.prefix}\0{root}\0".encode())
    for path in _sources(root):
        digest.update(str(path.relative_to(root)).encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()


def code_stamp() -> str:
    """A digest of every source file's identity on disk (inode, size, modification time):
    taken with ``code_key`` before the runner imports and again after, it tells a file
    edited meanwhile even when its content was put back."""
    digest = hashlib.sha256()
    for path in _sources(SOURCE_ROOT):
        with contextlib.suppress(OSError):
            st = path.stat()
            digest.update(f"{path}\0{st.st_ino}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
    return digest.hexdigest()


def prefect_env(env: dict[str, str]) -> dict[str, str]:
    """The Prefect settings an environment gives a run (the API URL left out: compared apart)."""
    return {k: v for k, v in env.items() if k.startswith("PREFECT_") and k != "PREFECT_API_URL"}


def startup_env(env: dict[str, str]) -> dict[str, str]:
    """The variables of ``env`` that a process reads as it starts (``STARTUP_ENV_PREFIXES``)."""
    return {k: v for k, v in env.items() if k.startswith(STARTUP_ENV_PREFIXES) or k in STARTUP_ENV_NAMES}


def _rlimits() -> dict[str, list[int]]:
    import resource

    return {name: list(resource.getrlimit(getattr(resource, name)))
            for name in sorted(dir(resource)) if name.startswith("RLIMIT_")}


def interpreter(env: dict[str, str], sys_path: list[str] | None = None) -> dict:
    """What this process took as it started and a fork would keep from the runner: the module
    search path as this interpreter built it (``sys_path``: as it was before any import), its
    flags and options, the start-up variables of ``env``, and the resource limits."""
    return {"executable": sys.executable, "sys_path": list(sys.path if sys_path is None else sys_path),
            "flags": list(sys.flags), "xoptions": {k: str(v) for k, v in sys._xoptions.items()},
            "warnoptions": list(sys.warnoptions), "env": startup_env(env), "rlimits": _rlimits()}


def mismatch(state: dict, env: dict[str, str], identity: dict) -> str | None:
    """Why a runner recorded as ``state`` cannot serve a run with ``env`` and ``identity``
    (``interpreter``), or None when it can. Each reason is one short phrase."""
    if env.get("PREFECT_API_URL") not in (None, "", state.get("api_url")):
        return "PREFECT_API_URL names another server"  # the run reports there, from a process of its own
    if {**RUN_PREFECT_ENV, **prefect_env(env)} != state.get("prefect_env"):  # the run's own setdefault
        return "other PREFECT_* settings"
    theirs = state.get("interpreter") or {}
    for field, what in (("executable", "another Python"), ("sys_path", "another module search path (sys.path)"),
                        ("env", "other start-up variables (PYTHON*, locale, thread counts, HOME)"),
                        ("flags", "other interpreter flags"), ("xoptions", "other -X options"),
                        ("warnoptions", "other warning options"), ("rlimits", "other resource limits")):
        if identity.get(field) != theirs.get(field):
            return what
    return None


def send(sock: socket.socket, message: dict, fds: list[int] | None = None) -> None:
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


def recv(sock: socket.socket, with_fds: bool = False) -> tuple[dict, list[int]]:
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
