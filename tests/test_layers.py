"""The house holds: each folder of pipeline/ one layer, imports pointing down only.

`lint-imports` checks the contracts in pyproject.toml (layers, only pipeline.run imports
Prefect, the pure model imports nothing above it); these tests run it and check that the
contract names every folder, so that a new folder or module cannot sit outside it.
"""

from __future__ import annotations

import ast
import importlib.util
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"


def _contracts() -> list[dict]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]["contracts"]


def _layers() -> list[str]:
    layers = next(c for c in _contracts() if c["type"] == "layers")["layers"]
    return [name.strip() for layer in layers for name in layer.split("|")]


def test_lint_imports_keeps_every_contract():
    command = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert command, "import-linter is a test requirement (pip install -e '.[test]')"
    done = subprocess.run([command, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert f"{len(_contracts())} kept, 0 broken" in done.stdout, done.stdout[-2000:]


def test_every_folder_of_the_package_is_a_layer_and_nothing_sits_beside_them():
    folders = {f"pipeline.{p.name}" for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    loose = sorted(p.name for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py",))
    assert folders == set(_layers()) - {"models"}, sorted(folders ^ (set(_layers()) - {"models"}))
    assert loose == [], f"modules outside every layer: {loose}"


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # the parent is a module, not a package
        return False


def _module_aliases(tree: ast.Module) -> dict[str, str]:
    """Names a file binds to drawlab modules (``from pipeline.fits import robust``, ``import a.b as c``)."""
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("pipeline", "models"):
            for a in node.names:
                if _is_module(f"{node.module}.{a.name}"):
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            aliases.update({a.asname: a.name for a in node.names if a.asname and a.name.startswith("pipeline.")})
    return aliases


def test_no_module_uses_another_modules_private_name():
    problems = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        aliases = _module_aliases(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("pipeline", "models"):
                problems += [f"{path.relative_to(ROOT)}:{node.lineno}: {node.module}.{a.name}" for a in node.names
                             if a.name.startswith("_") and not a.name.startswith("__")]
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases \
                    and node.attr.startswith("_") and not node.attr.startswith("__"):
                problems.append(f"{path.relative_to(ROOT)}:{node.lineno}: {aliases[node.value.id]}.{node.attr}")
    assert not problems, "\n".join(problems)
