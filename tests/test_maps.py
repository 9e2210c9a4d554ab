"""The maps a reader finds their way by stay true to the code, which is walked for what they must name:
ARCHITECTURE.md's module table has a row for every module (and no row for a module that is gone), each package's
docstring names every module and sub-package in it, and every exit code the command line can end with is in the
docs' table of exit codes and in ARCHITECTURE.md. (The artifact reference's completeness is `test_docs.py`'s.)"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import re
from pathlib import Path

import typer

import handover_cli
from handover_cli.errors import HandoverError

PACKAGE = Path(handover_cli.__file__).parent
ROOT = PACKAGE.parent
ARCHITECTURE = ROOT / "ARCHITECTURE.md"
EXIT_CODES_PAGE = ROOT / "docs" / "index.md"
EXIT_CODES_HEADING = "## Exit codes"


def modules() -> dict[str, Path]:
    """Every module's path relative to the package (`stages/merge.py`), with its file; packages as their
    `__init__.py`."""
    found = {}
    for info in pkgutil.walk_packages([str(PACKAGE)], prefix="handover_cli."):
        parts = info.name.split(".")[1:]
        relative = "/".join(parts) + ("/__init__.py" if info.ispkg else ".py")
        found[relative] = PACKAGE / relative
    return found


def table_modules(text: str) -> dict[str, str]:
    """The modules ARCHITECTURE.md's table names in its first column -> the row's first cell. A bare name after a
    path is in that path's folder (`stages/slice.py` · `extract.py`)."""
    named = {}
    for line in text.splitlines():
        if not line.startswith("| `"):
            continue
        first = line.split(" | ")[0]
        folder = ""
        for name in re.findall(r"`([^`]+)`", first):
            if "/" in name:
                folder = name.rsplit("/", 1)[0] + "/" if name.endswith(".py") else name
            if name.endswith(".py"):
                named[name if "/" in name else folder + name] = first
    return named


def test_every_module_has_a_row_in_architecture_md():
    rows = table_modules(ARCHITECTURE.read_text(encoding="utf-8"))
    own = {path for path in modules() if not path.endswith("__init__.py")}
    missing = sorted(own - rows.keys())
    assert not missing, "\n".join(
        f"handover_cli/{path} has no row in ARCHITECTURE.md's module table: add the row | `{path}` | what it holds | "
        "(or name it in its neighbours' row: | `a.py` · `b.py` | ...)"
        for path in missing
    )
    stale = sorted(rows.keys() - own)
    assert not stale, "\n".join(f"ARCHITECTURE.md has a row for {path}, which no longer exists" for path in stale)


def test_every_package_is_in_architecture_md():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    packages = sorted(path.removesuffix("__init__.py") for path in modules() if path.endswith("/__init__.py"))
    missing = [package for package in packages if f"`{package}`" not in text and f"{package} " not in text]
    assert not missing, f"ARCHITECTURE.md's package map does not show {', '.join(missing)}"


def _docstring_names(docstring: str) -> set[str]:
    """What a package docstring names in backticks: `objects.py`, `sources`, `static/` all count."""
    return {re.sub(r"(\.py|/)$", "", name) for name in re.findall(r"`([\w./]+)`", docstring)}


def test_every_package_docstring_names_its_modules():
    found = []
    for path, file in sorted({"__init__.py": PACKAGE / "__init__.py", **modules()}.items()):
        if not path.endswith("__init__.py"):
            continue
        package = file.parent
        docstring = ast.get_docstring(ast.parse(file.read_text(encoding="utf-8"))) or ""
        children = {info.name: info.ispkg for info in pkgutil.iter_modules([str(package)])}
        for name in sorted(children.keys() - _docstring_names(docstring)):
            child = f"handover_cli/{path.removesuffix('__init__.py')}{name}{'/' if children[name] else '.py'}"
            found.append(f"handover_cli/{path}: its docstring does not name `{name}` ({child}): say what it holds")
    assert not found, "\n".join(found)


# --- exit codes ---------------------------------------------------------------------------------------------

EXITS = {"Exit", "SystemExit", "exit"}  # typer.Exit(N), SystemExit(N), sys.exit(N)


def _called(node: ast.AST) -> str:
    """The name a call calls (`Exit` of `typer.Exit(...)`), "" for anything else."""
    return getattr(node.func, "attr", getattr(node.func, "id", "")) if isinstance(node, ast.Call) else ""


def _code_argument(call: ast.Call) -> ast.AST | None:
    keywords = {keyword.arg: keyword.value for keyword in call.keywords}
    return call.args[0] if call.args else keywords.get("code")


def exit_calls_in(source: str) -> set[int]:
    """The exit codes a module's text ends a command with by hand: `Exit(N)`, `SystemExit(N)`, `sys.exit(N)`, N
    a literal or a module constant; and where such a call passes on a parameter (`fail(message, code=1)`), the
    parameter's default and every value a call of that function gives it."""
    tree = ast.parse(source)
    constants = {
        target.id: node.value.value
        for node in tree.body
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant) and type(node.value.value) is int
        for target in node.targets
        if isinstance(target, ast.Name)
    }

    def value(node: ast.AST | None) -> set[int]:
        if isinstance(node, ast.Constant) and type(node.value) is int:
            return {node.value}
        return {constants[node.id]} if isinstance(node, ast.Name) and node.id in constants else set()

    codes: set[int] = set()
    passers: dict[str, int] = {}  # function -> position of the parameter it hands to Exit
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            params = [arg.arg for arg in node.args.args]
            defaults = dict(zip(params[len(params) - len(node.args.defaults) :], node.args.defaults, strict=True))
            for call in ast.walk(node):
                argument = _code_argument(call) if _called(call) in EXITS else None
                if isinstance(argument, ast.Name) and argument.id in params:
                    passers[node.name] = params.index(argument.id)
                    codes |= value(defaults.get(argument.id))
    for call in ast.walk(tree):
        name = _called(call)
        if name in EXITS:
            codes |= value(_code_argument(call))
        elif name in passers:
            keywords = {keyword.arg: keyword.value for keyword in call.keywords}
            position = passers[name]
            codes |= value(call.args[position] if len(call.args) > position else keywords.get("code"))
    return codes - {0}


def error_types() -> list[type[HandoverError]]:
    """Every `HandoverError` the package defines (each module imported): the CLI's guard exits with its
    `exit_code`."""
    for path in modules():
        if path != "__main__.py":
            importlib.import_module(
                "handover_cli." + path.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
            )
    found, todo = [], [HandoverError]
    while todo:
        found.append(todo.pop())
        todo += found[-1].__subclasses__()
    return found


def used_exit_codes() -> dict[int, list[str]]:
    """Exit code -> where it comes from: the error types, the hand-made exits anywhere in the package (the CLI
    reaches all of it), and typer's usage error for a bad command line."""
    used: dict[int, list[str]] = {typer.BadParameter.exit_code: ["typer's usage error"]}
    for error in error_types():
        used.setdefault(error.exit_code, []).append(f"{error.__module__}.{error.__qualname__}")
    for path, file in modules().items():
        for code in exit_calls_in(file.read_text(encoding="utf-8")):
            used.setdefault(code, []).append(f"handover_cli/{path}")
    return used


def documented_exit_codes() -> set[int]:
    page = EXIT_CODES_PAGE.read_text(encoding="utf-8")
    assert f"\n{EXIT_CODES_HEADING}\n" in page, f"docs/index.md has no '{EXIT_CODES_HEADING}' section"
    section = page.split(f"\n{EXIT_CODES_HEADING}\n", 1)[1].split("\n## ", 1)[0]
    return {int(code) for code in re.findall(r"^\| (\d+) \|", section, re.MULTILINE)}


def test_the_exit_finder_reads_every_form():
    source = """
INTERRUPTED = 130

def fail(message, code=1):
    raise typer.Exit(code)

def run():
    fail("x", 5)
    fail("y", code=6)
    raise typer.Exit(INTERRUPTED)
    raise typer.Exit()
    raise SystemExit(8)
    sys.exit(7)
"""
    assert exit_calls_in(source) == {1, 5, 6, 7, 8, 130}


def test_every_exit_code_is_in_the_docs():
    used = used_exit_codes()
    assert {1, 2, 3, 4, 130} <= used.keys()
    documented = documented_exit_codes()
    missing = sorted(used.keys() - documented)
    assert not missing, "\n".join(
        f"exit code {code} ({', '.join(used[code])}) has no row in docs/index.md's '{EXIT_CODES_HEADING}' table"
        for code in missing
    )
    stale = sorted(documented - used.keys() - {0})
    assert not stale, f"docs/index.md documents exit codes no code uses: {stale}"


def test_every_exit_code_is_in_architecture_md():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    row = next(line for line in text.splitlines() if line.startswith("| `cli/main.py`"))
    missing = [code for code in sorted(used_exit_codes()) if not re.search(rf"\b{code} [a-z]", row)]
    assert not missing, f"ARCHITECTURE.md's cli/main.py row does not list exit codes {missing} (`N meaning`)"
