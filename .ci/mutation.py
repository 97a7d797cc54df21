#!/usr/bin/env python3
"""Mutation testing of drawlab's checks with mutmut 3.10 (docs/testing.md, "Mutation").

    .venv/bin/python .ci/mutation.py GROUP              # run the group: mutmut run, then a count
    .venv/bin/python .ci/mutation.py all                # each group in turn
    .venv/bin/python .ci/mutation.py GROUP results      # any mutmut command, on the group's copy
    .venv/bin/python .ci/mutation.py GROUP show NAME    # a mutant's diff
    .venv/bin/python .ci/mutation.py GROUP run NAME...  # rerun some mutants (e.g. after a new test)

A group (``[tool.drawlab.mutation.GROUP]`` in pyproject.toml) names the files mutated
(``mutate``: globs as mutmut's ``only_mutate`` reads them) and the tests that cover them
(``tests``: paths or node ids). Only those tests run, which is what keeps a group within
minutes on two cores. Each group works in its own copy, ``mutants/GROUP/``, so that the
groups' results do not overwrite one another and a rerun only tries what changed.

mutmut reads its settings only from ``[tool.mutmut]`` (or setup.cfg) in the working
folder, one set per project; the groups need one set each. So this script hands mutmut the
group's settings by replacing its settings reader (``mutmut.configuration._config_reader``,
private, hence the exact pin ``mutmut==3.10.0`` in the ``mutation`` extra) in the process
that runs it, rather than rewriting pyproject.toml. Stdlib only; mutmut runs in the
interpreter that runs this script (the venv's, with ``pip install -e ".[mutation]"``).
CI does not run this: a group takes minutes to tens of minutes.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTMUT_VERSION = "3.10.0"
MAX_CHILDREN = 2  # the machines this runs on have two cores
NICE = 10

#: What mutmut copies besides the tests and pyproject.toml: the whole ``pipeline`` package
#: is the source (copied, and only the group's files mutated, so that the copy imports as
#: the package), and the packages and data the tests read.
ALSO_COPY = ["models", "migrations", "alembic.ini", "sample_data", "docs", "README.md"]

#: mutmut's exit codes of a tried mutant, as mutmut.stats names them (3.10).
STATUS = {0: "survived", 1: "killed", 3: "killed", 5: "no tests", 33: "no tests", 34: "skipped",
          36: "timeout", 24: "timeout", -24: "timeout", 152: "timeout", 255: "timeout",
          37: "caught by type check", -9: "segfault", -11: "segfault", None: "not checked"}

_BOOT = """
import json, sys
from mutmut import configuration
settings = json.loads(sys.argv[1])
configuration._config_reader = lambda: (lambda key, default: settings.get(key, default))
from mutmut.__main__ import cli
cli(sys.argv[2:], prog_name="mutmut")
"""


def groups(pyproject: Path = ROOT / "pyproject.toml") -> dict[str, dict]:
    """{group name: {"mutate": [...], "tests": [...]}} from pyproject.toml."""
    data = tomllib.loads(pyproject.read_text("utf-8"))
    return data["tool"]["drawlab"]["mutation"]


def mutmut_settings(name: str, group: dict) -> dict:
    """What mutmut's ``[tool.mutmut]`` would hold for this group."""
    return {
        "source_paths": ["pipeline"],
        "only_mutate": list(group["mutate"]),
        "do_not_mutate": list(group.get("do_not_mutate", [])),
        "also_copy": ALSO_COPY,
        "mutants_dir": f"mutants/{name}",
        "pytest_add_cli_args_test_selection": list(group["tests"]),
        "pytest_add_cli_args": ["-p", "no:cacheprovider"],
        # a mutant that makes the tests crawl (a permutation loop run long) is a timeout after
        # 6x its tests' time, not mutmut's 30x: on two cores those minutes are the run's
        "timeout_multiplier": 3.0,
    }


def counts(name: str) -> Counter:
    """Tried mutants of a group by status, from mutmut's ``*.meta`` files in its copy."""
    tally: Counter = Counter()
    for meta in sorted((ROOT / "mutants" / name).rglob("*.py.meta")):
        for code in json.loads(meta.read_text("utf-8"))["exit_code_by_key"].values():
            tally[STATUS.get(code, f"exit {code}")] += 1
    return tally


def mutmut(name: str, group: dict, args: list[str]) -> int:
    """Run ``mutmut ARGS`` with the group's settings, niced, in the project's root."""
    cmd = ["nice", "-n", str(NICE), sys.executable, "-c", _BOOT, json.dumps(mutmut_settings(name, group)), *args]
    return subprocess.run(cmd, cwd=ROOT).returncode


def check_mutmut() -> None:
    try:
        from importlib.metadata import PackageNotFoundError, version

        found = version("mutmut")
    except PackageNotFoundError:
        found = None
    if found != MUTMUT_VERSION:
        sys.exit(f'mutation: needs mutmut {MUTMUT_VERSION} (found {found}): pip install -e ".[mutation]"')


def main(argv: list[str]) -> int:
    known = groups()
    if not argv or argv[0] not in [*known, "all"]:
        print(f"usage: mutation.py {{{','.join([*known, 'all'])}}} [mutmut command ...]", file=sys.stderr)
        return 2
    check_mutmut()
    names = list(known) if argv[0] == "all" else [argv[0]]
    args = argv[1:] or ["run", "--max-children", str(MAX_CHILDREN)]
    if args[0] == "run" and "--max-children" not in args:
        args = ["run", "--max-children", str(MAX_CHILDREN), *args[1:]]
    worst = 0
    for name in names:
        code = mutmut(name, known[name], args)
        worst = max(worst, code)
        if args[0] == "run":
            tally = counts(name)
            print(f"mutation: {name}: {sum(tally.values())} mutants, "
                  + ", ".join(f"{status} {n}" for status, n in sorted(tally.items())))
    return worst


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
