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

#: Exit status of a command stopped by the user's mistake (as click's usage errors).
USER_ERROR_EXIT = 2

#: Optional extras of pyproject.toml, by the top-level module each one provides.
EXTRA_OF_MODULE = {
    "prefect_dask": "dask",
    "distributed": "dask",
    "dask": "dask",
    "psycopg": "postgres",
    "pyarrow": "parquet",
}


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
    """The UserError for a file or folder the user pointed at that cannot be written."""
    import errno

    if not (isinstance(err, PermissionError) or err.errno in (errno.EROFS, errno.ENOSPC)):
        return None
    where = err.filename or "a file"
    return UserError(f"{where}: {err.strerror or err} (a read-only --out folder? choose another one)")


__all__ = ["EXTRA_OF_MODULE", "USER_ERROR_EXIT", "UserError", "missing_extra", "unwritable"]
