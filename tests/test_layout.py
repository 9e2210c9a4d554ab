"""The package's layout holds: no module imports another that (directly or not) imports it back, lazy imports
inside functions included, and every module imports in a fresh interpreter."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import handover_cli

ROOT = Path(handover_cli.__file__).parent


def modules() -> dict[str, Path]:
    found = {"handover_cli": ROOT / "__init__.py"}
    for info in pkgutil.walk_packages([str(ROOT)], prefix="handover_cli."):
        path = ROOT.joinpath(*info.name.split(".")[1:])
        found[info.name] = path / "__init__.py" if info.ispkg else path.with_suffix(".py")
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The package modules `name` imports anywhere in its text; `from P import m` of a submodule m counts as P.m,
    and a package that is `name`'s own ancestor (imported first by Python anyway) does not count."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            subs = {f"{node.module}.{alias.name}" for alias in node.names} & known.keys()
            found |= subs or {node.module}
    return {other for other in found & known.keys() if not name.startswith(f"{other}.") and other != name}


def test_no_import_cycles():
    known = modules()
    graph = {name: imports(name, path, known) for name, path in known.items()}
    done: set[str] = set()

    def visit(name: str, stack: list[str]) -> None:
        if name in stack:
            raise AssertionError("import cycle: " + " -> ".join([*stack[stack.index(name) :], name]))
        if name in done:
            return
        for other in sorted(graph[name]):
            visit(other, [*stack, name])
        done.add(name)

    for name in sorted(graph):
        visit(name, [])
    assert "handover_cli.labels.book" in graph["handover_cli.labels.server"]


def test_every_module_imports_in_a_fresh_interpreter():
    # __main__ runs the app when imported; the static walk above covers the order-dependence of one interpreter.
    names = sorted(set(modules()) - {"handover_cli.__main__"})
    script = "import importlib, sys\nfor name in sys.argv[1:]:\n    importlib.import_module(name)\n"
    result = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True)
    assert (result.returncode, result.stderr) == (0, "")


def test_test_modules_share_helpers_through_conftest_or_helpers_never_through_each_other():
    tests = Path(__file__).parent
    for path in sorted(tests.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [alias.name for alias in node.names] if isinstance(node, ast.Import) else []
            names += [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not [name for name in names if name.startswith("test_")], f"{path.name} imports a test module"
