"""The user's mistakes, as opposed to drawlab's bugs.

Raise ``UserError`` anywhere below the command line for input the user can fix (a
``--db`` that is not a database, an ``--out`` folder that cannot be written, a missing
optional extra). The ``drawlab`` entry point (``pipeline.cli.entry``) prints it as one
line, ``error: <message>``, on stderr and exits with status 2; nothing is printed as a
traceback. The message names the option, file, line and field where they apply.

Any other exception is a bug and keeps its traceback. Bad test folders are not
``UserError``: ingest reports them as ``labformat.RecordError`` and goes on.
"""

from __future__ import annotations

import errno

#: Exit status of a command stopped by the user's mistake (as click's usage errors).
USER_ERROR_EXIT = 2

#: Optional extras of pyproject.toml, by the top-level module each one provides.
EXTRA_OF_MODULE = {
    "prefect_dask": "dask",
    "distributed": "dask",
    "dask": "dask",
    "psycopg": "postgres",
    "pyarrow": "parquet",
    "lammps": "dem",
}


# read-only or not permitted, a file where a folder belongs (or the reverse), disk full
_USER_PATH_ERRNOS = frozenset(
    {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.EEXIST, errno.EISDIR, errno.ENOSPC}
)


class UserError(Exception):
    """A mistake the user can fix; ``str()`` is the one line shown after ``error: ``."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


def missing_extra(err: ImportError) -> UserError | None:
    """The UserError telling how to install the extra that provides the missing module."""
    name = (getattr(err, "name", None) or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(name)
    if extra is None:
        return None
    return UserError(
        f"this needs the optional {extra!r} extra ({name} is not installed): "
        f'pip install -e ".[{extra}]"'
    )


def unwritable(err: OSError) -> UserError | None:
    """The UserError for a path the user gave that cannot be written (read-only, a file
    where a folder belongs, a full disk); None for any other OSError, which stays a bug."""
    if err.errno not in _USER_PATH_ERRNOS or not err.filename:
        return None
    return UserError(f"cannot write {err.filename}: {err.strerror or err} (choose another --out folder)")


__all__ = ["EXTRA_OF_MODULE", "USER_ERROR_EXIT", "UserError", "missing_extra", "unwritable"]
