"""The mutation groups of .ci/mutation.py (docs/testing.md, "Mutation") point at real code
and real tests, and their mutated copies stay out of the suite. No mutant is run here."""

from __future__ import annotations

import glob
import importlib.util
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))


def _script():
    spec = importlib.util.spec_from_file_location("mutation", ROOT / ".ci" / "mutation.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MUTATION = _script()
GROUPS = MUTATION.groups()


def test_the_checks_named_in_the_issue_each_have_a_group():
    assert set(GROUPS) == {"stats", "heldout", "status", "plausibility"}


@pytest.mark.parametrize("name", sorted(GROUPS))
def test_a_groups_files_exist_and_lie_in_the_copied_source(name):
    group = GROUPS[name]
    settings = MUTATION.mutmut_settings(name, group)
    for pattern in group["mutate"]:
        files = glob.glob(pattern, root_dir=ROOT)
        assert files, f"{name}: {pattern} matches no file"
        assert all(f.endswith(".py") and f.startswith(tuple(settings["source_paths"])) for f in files), files


@pytest.mark.parametrize("name", sorted(GROUPS))
def test_a_groups_tests_exist_and_import_what_it_mutates(name):
    group = GROUPS[name]
    modules = {p.removesuffix(".py").replace("/", ".").removesuffix(".*")
               for p in group["mutate"]}
    texts = []
    for selection in group["tests"]:
        if selection.startswith("-"):  # a pytest option (--deselect); its value is checked as a node id
            continue
        path, _, test = selection.partition("::")
        target = ROOT / path
        assert target.exists(), f"{name}: {path} does not exist"
        files = sorted(target.rglob("test_*.py")) if target.is_dir() else [target]
        assert files, f"{name}: no test file under {path}"
        text = "".join(f.read_text("utf-8") for f in files)
        if test:
            assert f"def {test.split('[')[0]}(" in text, f"{name}: no test {test} in {path}"
        texts.append(text)
    # each mutated module is imported by at least one of the selected test files (a mutant
    # no selected test reaches would count as "no tests", not as a verdict)
    for module in modules:
        assert any(module in t for t in texts), f"{name}: no selected test imports {module}"


def test_the_copies_mutmut_reads_are_there_and_the_copy_is_kept_out():
    for path in MUTATION.ALSO_COPY:
        assert (ROOT / path).exists(), path
    assert "mutants" in PYPROJECT["tool"]["pytest"]["ini_options"]["norecursedirs"]
    assert "mutants/" in (ROOT / ".gitignore").read_text("utf-8").splitlines()


def test_mutmut_is_an_extra_of_its_own_pinned_to_the_version_the_script_patches():
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert extras["mutation"] == [f"mutmut=={MUTATION.MUTMUT_VERSION}"]
    assert not any("mutmut" in requirement for requirement in extras["test"])


def test_each_group_copies_into_its_own_folder():
    folders = {MUTATION.mutmut_settings(n, g)["mutants_dir"] for n, g in GROUPS.items()}
    assert len(folders) == len(GROUPS) and all(f.startswith("mutants/") for f in folders)
