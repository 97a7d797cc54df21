"""CI cannot pass by skipping: under CI=true the conftest turns every skip into a failure, and
.ci/run is strict by itself (a missing backend or browser fails it; its tests run with CI=true)
unless a local run opts out with DRAWLAB_CI_LENIENT=1."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROBE = '''
import pytest

def test_needs_a_backend():
    pytest.skip("no such backend here")

def test_runs():
    assert True
'''


def run_probe(tmp_path: Path, ci: str | None) -> subprocess.CompletedProcess:
    probe = tmp_path / "test_probe.py"
    probe.write_text(PROBE)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "tests.conftest", "-q", "-ra", "-p", "no:cacheprovider",
                           str(probe)], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)


def test_a_skip_fails_under_ci(tmp_path):
    done = run_probe(tmp_path, "true")
    assert done.returncode == 1, done.stdout
    assert "1 failed, 1 passed" in done.stdout
    assert "skipped under CI, which must run every test: " in done.stdout and "no such backend here" in done.stdout


def test_a_skip_is_named_locally(tmp_path):
    done = run_probe(tmp_path, None)
    assert done.returncode == 0, done.stdout
    assert "1 passed, 1 skipped" in done.stdout and "SKIPPED [1]" in done.stdout and "no such backend here" in done.stdout


FAKE_PYTHON = """#!/bin/sh
# python3 -m venv DIR: a venv whose pip succeeds and whose python says what pytest would be told
[ "$1" = "-m" ] && [ "$2" = "venv" ] || exit 97
mkdir -p "$3/bin"
printf '#!/bin/sh\\nexit 0\\n' > "$3/bin/pip"
printf '#!/bin/sh\\necho "tests run with CI=${CI-unset}"\\n' > "$3/bin/python"
chmod +x "$3/bin/pip" "$3/bin/python"
"""


def ci_script_without(tmp_path: Path, *, postgresql: bool, chromium: bool, ci: bool = True,
                      lenient: bool = False, fake_tests: bool = False):
    """Run a copy of .ci/run where apt-get fails and PostgreSQL or chromium is absent.

    The copy lives in tmp_path, so whatever it does past its checks (a venv, pip) touches
    nothing of the repository's. ``fake_tests``: a python3 whose venv only says what CI is
    for the tests (and a chromium that is only there).
    """
    (tmp_path / ".ci").mkdir()
    (tmp_path / ".ci" / "run").write_text((REPO / ".ci" / "run").read_text())
    shims = tmp_path / "shims"
    shims.mkdir()
    apt = shims / "apt-get"
    apt.write_text("#!/bin/sh\necho 'E: Unable to locate package (test shim)' >&2\nexit 100\n")
    apt.chmod(0o755)
    if fake_tests:
        for name, text in (("python3", FAKE_PYTHON), ("chromium", "#!/bin/sh\nexit 0\n")):
            (shims / name).write_text(text)
            (shims / name).chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k not in {"CI", "DRAWLAB_TEST_PG_URL", "DRAWLAB_CI_LENIENT"}}
    env["PATH"] = f"{shims}:{env.get('PATH', '/usr/bin:/bin')}"
    if ci:
        env["CI"] = "true"
    if lenient:
        env["DRAWLAB_CI_LENIENT"] = "1"
    if not postgresql:
        (tmp_path / "no-postgresql").mkdir()
        env["DRAWLAB_CI_PG_ROOT"] = str(tmp_path / "no-postgresql")
    else:
        env["DRAWLAB_TEST_PG_URL"] = "postgresql+psycopg://nobody@127.0.0.1:1/none"  # not started by the script
    if not chromium:
        env["DRAWLAB_CI_CHROMIUM"] = "no-such-browser-drawlab"
    return subprocess.run(["bash", str(tmp_path / ".ci" / "run")], env=env, capture_output=True, text=True,
                          timeout=300, stdin=subprocess.DEVNULL)


def test_ci_fails_without_postgresql(tmp_path):
    done = ci_script_without(tmp_path, postgresql=False, chromium=True)
    assert done.returncode == 1, done.stderr
    assert "ERROR: no PostgreSQL server" in done.stderr
    assert not (tmp_path / ".venv").exists()  # it stopped before installing anything


def test_ci_fails_without_chromium(tmp_path):
    done = ci_script_without(tmp_path, postgresql=True, chromium=False)
    assert done.returncode == 1, done.stderr
    assert "ERROR: chromium could not be installed" in done.stderr
    assert "Unable to locate package (test shim)" in done.stderr  # apt's own words are shown
    assert not (tmp_path / ".venv").exists()


def test_ci_is_strict_without_being_told(tmp_path):
    done = ci_script_without(tmp_path, postgresql=False, chromium=True, ci=False)
    assert done.returncode == 1, done.stderr
    assert "ERROR: no PostgreSQL server" in done.stderr and "DRAWLAB_CI_LENIENT=1" in done.stderr
    assert not (tmp_path / ".venv").exists()


def test_ci_runs_its_tests_under_ci_without_being_told(tmp_path):
    done = ci_script_without(tmp_path, postgresql=True, chromium=True, ci=False, fake_tests=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "tests run with CI=true"  # tests/conftest.py: a skip is a failure


def test_a_local_run_opts_out_explicitly(tmp_path):
    done = ci_script_without(tmp_path, postgresql=False, chromium=False, lenient=True, fake_tests=True)
    assert done.returncode == 0, done.stderr
    assert "WARNING: no PostgreSQL server" in done.stderr and "ERROR" not in done.stderr
    assert "WARNING: chromium could not be installed" in done.stderr
    assert done.stdout.strip() == "tests run with CI=unset"  # its skips stay skips, named by pytest
