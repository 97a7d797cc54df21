"""What `drawlab run` and the warm runner agree on: where they meet, the framing, the code key.

A message is a 4-byte length, then JSON; the client's first message carries its stdin,
stdout and stderr as file descriptors. No Prefect and nothing heavy here: the client side
(``pipeline.run.warm.client``) must stay cheap.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import struct
import sys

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
_PACKAGES = ("pipeline", "models", "migrations")


def code_key() -> str:
    """Python, the state of its installed packages, and drawlab's every source and template
    file (where they are and a digest of their contents)."""
    import sysconfig

    root = SOURCE_ROOT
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
