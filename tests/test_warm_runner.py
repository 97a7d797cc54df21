"""The warm runner serves a run only as a fresh `drawlab run` would be: the code it imported
is the code on disk, the interpreter starts the same way, the run dies with its runner, and
Ctrl-Z stops the run with its client. Real processes throughout: a Prefect server and its
runner for the module, `drawlab run` clients, signals and /proc."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.core.provenance import SOURCE_ROOT
from pipeline.core.tempfiles import process_alive
from pipeline.labfiles.simulated import simulate_batch
from pipeline.model.synthetic import table1_schemes
from pipeline.run import localserver
from pipeline.run.warm import protocol as warmrun

DRAWLAB = str(Path(sys.executable).with_name("drawlab"))

#: In the runner process only (never in a client): once the runner has imported
#: ``pipeline.cli.run``, the file is edited on disk, as a user saving it in the second after
#: `drawlab server start`. The edit makes `drawlab run` say which code ran, and where.
EDIT_ON_IMPORT = '''
import os, sys
FLAG = os.environ.get("DRAWLAB_TEST_EDIT_FLAG")
if FLAG and "pipeline.cli.warm" in " ".join(sys.orig_argv) and not os.path.exists(FLAG):
    import importlib.machinery

    class EditAfterImport:
        def find_spec(self, name, path, target=None):
            if name != "pipeline.cli.run":
                return None
            spec = importlib.machinery.PathFinder.find_spec(name, path)
            exec_module = spec.loader.exec_module

            def exec_then_edit(module):
                exec_module(module)
                with open(module.__file__) as f:
                    text = f.read()
                with open(module.__file__, "w") as f:
                    f.write(text.replace(%(old)r, %(new)r))
                open(FLAG, "w").close()

            spec.loader.exec_module = exec_then_edit
            return spec

    sys.meta_path.insert(0, EditAfterImport())
'''
FIRST_LINE = "    from pipeline.core.names import chosen_laws\n"
SAYS_WHICH = ("    import os\n    typer.echo('[edited]' + (' warm' if os.environ.get('DRAWLAB_WARM_RUNNER_CHILD') "
              "else ' own process'))\n" + FIRST_LINE)


def base_env(**extra: str) -> dict[str, str]:
    return {**{k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}, **extra}


def drawlab(*args: str, cwd: Path, env: dict[str, str] | None = None, script: str = DRAWLAB):
    return subprocess.run([script, *args], capture_output=True, text=True, cwd=cwd, env=env or base_env(),
                          timeout=600)


def wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


def latest_run(db: Path) -> tuple | None:
    if not db.exists():
        return None
    with sqlite3.connect(db) as c:
        try:
            return c.execute("SELECT run_id, status, pid FROM pipeline_run ORDER BY run_id DESC LIMIT 1").fetchone()
        except sqlite3.OperationalError:  # not migrated yet
            return None


def runs(db: Path) -> dict[int, str]:
    with sqlite3.connect(db) as c:
        return dict(c.execute("SELECT run_id, status FROM pipeline_run").fetchall())


def proc_state(pid: int) -> str:
    """The one-letter state in /proc/PID/stat (T: stopped), '' when gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """A drawlab server for the module (its home, with a data folder of two schemes beside it)."""
    root = tmp_path_factory.mktemp("warm")
    saved = os.environ.get(localserver.HOME_ENV)
    os.environ[localserver.HOME_ENV] = str(root / "server-home")
    try:
        started = drawlab("server", "start", cwd=root)
        assert started.returncode == 0, started.stdout + started.stderr
        simulate_batch(root / "data", [table1_schemes()[i] for i in (0, 4)], repetitions=2, seed=3)
        yield root
    finally:
        localserver.stop()
        if saved is None:
            os.environ.pop(localserver.HOME_ENV, None)
        else:
            os.environ[localserver.HOME_ENV] = saved


def runner_of_this_code(root: Path) -> int:
    """`drawlab server start` (it renews a runner of other code); the runner's pid."""
    started = drawlab("server", "start", cwd=root)
    assert started.returncode == 0, started.stdout + started.stderr
    pid = localserver.runner_pid()
    assert pid is not None, (root / "server-home" / localserver.LOG_FILE).read_text()[-2000:]
    return pid


def running_client(args: list[str], cwd: Path, **popen) -> tuple[subprocess.Popen, int]:
    """A warm `drawlab run` whose run has started computing: (the client, the run's pid)."""
    proc = subprocess.Popen([DRAWLAB, "run", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=cwd, env=base_env(), **popen)
    for line in proc.stdout:
        if line.startswith("prefect:"):
            assert "(warm runner: drawlab server)" in line, line
            break
    else:
        raise AssertionError(f"the run ended before it started: {proc.wait()} {proc.stderr.read()}")
    db = cwd / "r.db"
    assert wait_for(lambda: (latest_run(db) or (0, ""))[1] == "running", 60)
    return proc, latest_run(db)[2]


def test_a_file_edited_while_the_runner_imports_it_is_never_served_from_memory(warm, tmp_path):
    """(1) The key is of the files before the runner's imports, and checked again at each request."""
    src = tmp_path / "src"  # drawlab's code, a copy of its own, first on the path of every process here
    for package in ("pipeline", "models", "migrations"):
        shutil.copytree(SOURCE_ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__"))
    assert (src / "pipeline/cli/run.py").read_text().count(FIRST_LINE) == 1
    (src / "sitecustomize.py").write_text(EDIT_ON_IMPORT % {"old": FIRST_LINE, "new": SAYS_WHICH})
    env = base_env(PYTHONPATH=str(src))
    flag = tmp_path / "edited"
    started = drawlab("server", "start", cwd=tmp_path, env={**env, "DRAWLAB_TEST_EDIT_FLAG": str(flag)})
    assert started.returncode == 0 and flag.exists(), started.stdout + started.stderr
    (tmp_path / "empty").mkdir()
    args = ("run", "--data", "empty", "--db", "e.db", "--out", "out")

    done = drawlab(*args, cwd=tmp_path, env=env)
    assert "[edited]" in done.stdout, done.stdout + done.stderr  # the code on disk ran, not the code imported before
    assert done.returncode == 1 and "no test folder found" in done.stderr
    log = (warm / "server-home" / localserver.LOG_FILE).read_text()
    assert "drawlab's files changed while the runner imported them: not serving" in log
    assert "[edited] warm" in done.stdout  # the runner was started again, on the files as they are now

    # edited again while the runner is up; the record made to agree with the files, as when the
    # edit lands between the client's check and the runner's: the runner refuses, the client runs
    run_py = src / "pipeline/cli/run.py"
    run_py.write_text(run_py.read_text().replace("[edited]", "[edited again]"))
    key = subprocess.run([sys.executable, "-c", "from pipeline.run.warm.protocol import code_key; print(code_key())"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, check=True).stdout.strip()
    record = warm / "server-home" / warmrun.STATE_FILE
    record.write_text(json.dumps({**json.loads(record.read_text()), "key": key}))
    again = drawlab(*args, cwd=tmp_path, env=env)
    assert "[edited again] own process" in again.stdout, again.stdout + again.stderr
    assert again.returncode == 1 and "no test folder found" in again.stderr  # once, in the client's process
    log = (warm / "server-home" / localserver.LOG_FILE).read_text()
    assert "not serving a run: drawlab's code changed since the runner started" in log


def test_another_module_path_or_start_up_variable_runs_in_its_own_process(warm, tmp_path):
    """(2) sys.path as the client's interpreter built it and the PYTHON* variables must match."""
    runner_of_this_code(warm)
    args = ["run", "--data", str(warm / "data"), "--db", "r.db", "--out", "out"]
    first = drawlab(*args, cwd=tmp_path)
    assert first.returncode == 0 and "(warm runner: drawlab server)" in first.stdout, first.stdout + first.stderr

    def ran_itself(env: dict[str, str] | None = None, script: str = DRAWLAB) -> bool:
        """Whether a no-op run was recorded by the client's own process (not by a runner's child)."""
        proc = subprocess.Popen([script, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=tmp_path, env=env or base_env())
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0 and "prefect: not started" in out, out + err
        return latest_run(tmp_path / "r.db")[2] == proc.pid

    assert not ran_itself()  # the same interpreter, started the same way: served
    shadow = tmp_path / "shadow"  # e.g. a module of one's own that hides an installed one
    shadow.mkdir()
    assert ran_itself(base_env(PYTHONPATH=str(shadow)))
    def another(name: str) -> str:  # a value other than this process's (a Dask cluster sets some)
        return "1" if os.environ.get(name) != "1" else "2"

    assert ran_itself(base_env(PYTHONHASHSEED=another("PYTHONHASHSEED")))
    assert ran_itself(base_env(OPENBLAS_NUM_THREADS=another("OPENBLAS_NUM_THREADS")))  # read as NumPy loads
    elsewhere = tmp_path / "bin"  # the script's own folder is sys.path[0]: a module there would be imported
    elsewhere.mkdir()
    shutil.copy2(DRAWLAB, elsewhere / "drawlab")
    assert ran_itself(script=str(elsewhere / "drawlab"))
    assert not ran_itself()

    state = json.loads((warm / "server-home" / warmrun.STATE_FILE).read_text())
    other = {**state["interpreter"], "sys_path": [str(shadow), *state["interpreter"]["sys_path"]]}
    with socket.socket(socket.AF_UNIX) as sock, open(os.devnull, "r+") as null:  # the runner checks too
        sock.connect(str(warm / "server-home" / warmrun.SOCKET_FILE))
        warmrun.send(sock, {"argv": args, "cwd": str(tmp_path), "env": base_env(), "interpreter": other},
                     [null.fileno()] * 3)
        assert warmrun.recv(sock)[0] == {"refused": "another module search path (sys.path)"}


def test_ctrl_z_stops_the_run_with_its_client_and_fg_continues_both(warm, tmp_path):
    """(4) SIGTSTP to the client stops the run's process group and the client; SIGCONT continues them."""
    runner_of_this_code(warm)
    args = ["--data", str(warm / "data"), "--db", "r.db", "--out", "out"]
    # a group of its own in this session, as a shell's job (in an orphaned group Ctrl-Z stops nothing)
    client, run = running_client(args, tmp_path, process_group=0)
    try:
        client.send_signal(signal.SIGTSTP)  # what Ctrl-Z in its terminal sends it
        assert wait_for(lambda: proc_state(client.pid) == "T" and proc_state(run) == "T", 30), \
            (proc_state(client.pid), proc_state(run))
        assert latest_run(tmp_path / "r.db")[1] == "running"
        client.send_signal(signal.SIGCONT)  # fg
        assert wait_for(lambda: proc_state(run) not in ("T", "t"), 30)
        out, err = client.communicate(timeout=300)
    finally:
        if client.poll() is None:
            client.send_signal(signal.SIGCONT)
            client.kill()
    assert client.returncode == 0, out + err
    assert latest_run(tmp_path / "r.db")[1:] == ("completed", run)


def test_a_run_dies_with_its_runner_and_its_client_says_so(warm, tmp_path):
    """(3) A runner killed mid-run leaves no orphan: the run is killed too (the next run records it
    interrupted), and the client says so with exit status 1."""
    runner = runner_of_this_code(warm)
    args = ["--data", str(warm / "data"), "--db", "r.db", "--out", "out"]
    client, run = running_client(args, tmp_path)
    client.send_signal(signal.SIGSTOP)  # the client can do nothing now: the run must die of its runner's death
    try:
        assert wait_for(lambda: proc_state(client.pid) == "T", 30)
        os.kill(runner, signal.SIGKILL)
        assert wait_for(lambda: not process_alive(run), 30), proc_state(run)
    finally:
        client.send_signal(signal.SIGCONT)
    assert client.wait(timeout=60) == 1
    said = client.stderr.read()
    assert "error: the warm runner stopped before its run" in said and "killed with it" in said, said
    assert latest_run(tmp_path / "r.db")[1:] == ("running", run)  # it never finished: no 'completed'
    assert not (tmp_path / "out" / "report" / "report.html").exists()
    after = drawlab("run", *args, cwd=tmp_path)  # no runner now: in its own process
    assert after.returncode == 0 and "(warm runner" not in after.stdout, after.stdout + after.stderr
    assert "run 1 had stopped without finishing (process gone): recorded as interrupted" in after.stdout
    assert runs(tmp_path / "r.db") == {1: "interrupted", 2: "completed"}
