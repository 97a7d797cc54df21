"""Files written under a temporary name and then renamed, and the leftovers of dead writers.

A file is written to ``.NAME.HOST-PID.THREAD.tmp`` beside its final name and renamed over
it when complete, so a reader finds the whole file or none. A writer killed mid-write
leaves its temporary file behind: ``remove_leftovers`` deletes those of processes of this
host that are gone (older names without a host, ``.NAME.PID[.THREAD].tmp``, are judged
by their pid alone).
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import threading
from pathlib import Path

_NAME = re.compile(r"^\..+?\.(?:(?P<host>[A-Za-z0-9_-]+)-)?(?P<pid>\d+)(?:\.\d+)?\.tmp$")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())


def temporary_name(path: Path) -> Path:
    """Where ``path`` is written before it is renamed into place."""
    return path.with_name(f".{path.name}.{_host()}-{os.getpid()}.{threading.get_ident()}.tmp")


@contextlib.contextmanager
def replacing(path: Path):
    """Yield ``temporary_name(path)`` to write; it replaces ``path`` once the block ends
    without error, and is removed otherwise (a reader never finds half a file)."""
    path = Path(path)
    tmp = temporary_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: Path, data: bytes | str) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` through ``replacing``."""
    with replacing(path) as tmp:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)
    return Path(path)


def write_if_changed(path: Path, data: bytes | str) -> bool:
    """``write_atomic`` unless ``path`` already holds exactly ``data``; True when written.

    A file left alone keeps its inode and mtime, so rsync, make and file watchers see only
    the files whose content changed."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        if os.path.getsize(path) == len(raw) and Path(path).read_bytes() == raw:
            return False
    except OSError:  # no such file yet, or unreadable: write it
        pass
    write_atomic(path, raw)
    return True


def process_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (one we may not signal counts as alive)."""
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # gone, or no pid at all
        return False
    except PermissionError:
        return True
    return True


def leftovers(folder: Path, *, own: bool = False) -> list[Path]:
    """Temporary files under ``folder`` of dead writers on this host (``own``: of this process)."""
    found = []
    if not Path(folder).is_dir():
        return found
    for path in Path(folder).rglob(".*.tmp"):
        m = _NAME.match(path.name)
        if not m or (m["host"] is not None and m["host"] != _host()):
            continue
        pid = int(m["pid"])
        if (pid == os.getpid()) if own else (pid != os.getpid() and not process_alive(pid)):
            found.append(path)
    return found


def remove_leftovers(folder: Path, *, own: bool = False) -> list[Path]:
    """Delete ``leftovers(folder, own=own)``; the paths removed."""
    removed = []
    for path in leftovers(folder, own=own):
        try:
            path.unlink()
            removed.append(path)
        except FileNotFoundError:  # renamed or removed meanwhile
            pass
    return removed
