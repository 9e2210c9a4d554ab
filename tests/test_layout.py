"""The package's layout holds: no module imports another that (directly or not) imports it back, lazy imports
inside functions included; no stage imports another; every module imports in a fresh interpreter; no module
reaches for another's private (`_name`) names; the lists several modules need (precisions, image suffixes) are each
written once; and every loader reads weights as data."""

from __future__ import annotations

import ast
import pkgutil
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import handover_cli

ROOT = Path(handover_cli.__file__).parent
BENCHMARKS = ROOT.parent / "benchmarks"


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


def stage_of(name: str) -> str | None:
    """The stage a module under `stages/` is part of: its package (`stages/extract/`), or for a flat module the
    first word of its name, under which a stage keeps its parts (`evaluate_folds` is `evaluate`'s)."""
    parts = name.split(".")
    if parts[:2] != ["handover_cli", "stages"] or len(parts) < 3:
        return None
    return parts[2].split("_")[0]


def test_no_stage_imports_another():
    known = modules()
    found = []
    for name, path in sorted(known.items()):
        mine = stage_of(name)
        for other in sorted(imports(name, path, known)) if mine is not None else []:
            theirs = stage_of(other)
            if theirs not in (None, mine):
                found.append(f"{name} imports {other}")
    assert not found, "\n".join(
        f"{use}: move what they share below stages/ (session/, learning/, perception/)" for use in found
    )


def private_uses(name: str, path: Path, known: dict[str, Path]) -> list[str]:
    """Where `name` takes a `_private` name from another package module: `from M import _x`, or `m._x` of a module
    `m` it imported (lazily included). Dunders are not private."""

    def private(attr: str) -> bool:
        return attr.startswith("_") and not attr.startswith("__")

    found, modules = [], {}
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in known and node.module != name:
            for alias in node.names:
                if f"{node.module}.{alias.name}" in known:
                    modules[alias.asname or alias.name] = f"{node.module}.{alias.name}"
                elif private(alias.name):
                    found.append(f"{name}:{node.lineno} imports {alias.name} from {node.module}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known and alias.asname:
                    modules[alias.asname] = alias.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and private(node.attr):
            other = modules.get(node.value.id)
            if other is not None and other != name:
                found.append(f"{name}:{node.lineno} uses {other}.{node.attr}")
    return found


def test_no_two_modules_share_a_basename():
    """`config.py` beside `stages/extract/config.py` made a reader ask which one a traceback or an import meant."""
    by_name: dict[str, list[str]] = {}
    for name, path in modules().items():
        if path.name != "__init__.py":
            by_name.setdefault(path.name, []).append(name)
    assert {base: names for base, names in by_name.items() if len(names) > 1} == {}


def test_no_module_uses_another_modules_private_names():
    known = modules()
    found = [use for name, path in sorted(known.items()) for use in private_uses(name, path, known)]
    assert not found, "\n".join(
        f"{use}: make it public in its module (no leading _), or keep it there" for use in found
    )


def test_no_benchmark_uses_the_packages_private_names():
    known = modules()
    found = [use for path in sorted(BENCHMARKS.glob("*.py")) for use in private_uses(path.stem, path, known)]
    assert not found, "\n".join(f"{use}: make it public in its module, or use the public API" for use in found)


def test_the_private_name_finder_reads_every_form(tmp_path):
    module = tmp_path / "m.py"
    module.write_text(
        "from handover_cli.io.store import _x, __version__, atomic_write_json\n"
        "from handover_cli.io import store as io_store\n"
        "import handover_cli.io.frame_sources as frames\n"
        "def f():\n    return io_store._y, frames._z, frames.__doc__\n"
    )
    known = {"handover_cli.io": ROOT / "io", "handover_cli.io.store": ROOT, "handover_cli.io.frame_sources": ROOT}
    uses = [use.split(" ", 1)[1] for use in private_uses("m", module, known)]
    assert uses == [
        "imports _x from handover_cli.io.store",
        "uses handover_cli.io.store._y",
        "uses handover_cli.io.frame_sources._z",
    ]


ONCE = {  # a list several modules need -> the one module that spells it out
    "precision names": ({"fp32", "bf16", "fp16"}, "handover_cli.devices"),
    "image suffixes": ({".jpg", ".png", ".tif"}, "handover_cli.io.images"),
}


def test_each_shared_list_is_written_once():
    written: dict[str, list[str]] = {what: [] for what in ONCE}
    for name, path in sorted(modules().items()):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Tuple | ast.List | ast.Set):
                strings = {item.value for item in node.elts if isinstance(item, ast.Constant)}
                written.update({what: [*written[what], name] for what, (names, _) in ONCE.items() if names <= strings})
    assert written == {what: [home] for what, (_, home) in ONCE.items()}


# A default several modules take -> the one module that writes it; the others import its name.
DEFAULTS = {
    "the local servers' address": ("127.0.0.1", "handover_cli.loopback"),
    "the labeller's port": (8000, "handover_cli.loopback"),
}
# Parameters whose default is slicing's (`config.EVERY`, `SLICE_FORMAT`, `SLICE_QUALITY`), by name, and the modules
# that take them (the live preview's JPEG quality is another setting).
SLICE_DEFAULTS = {"every", "fmt", "quality"}
SLICERS = {
    "handover_cli.cli.frames",
    "handover_cli.stages.slice",
    "handover_cli.io.frame_sources",
    "handover_cli.io.video",
}


def _defaults(tree: ast.AST):
    """(parameter name, default node) of every function's parameters and every dataclass field in `tree`."""
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            args = node.args
            yield from zip(
                [a.arg for a in args.args[len(args.args) - len(args.defaults) :]], args.defaults, strict=True
            )
            yield from ((a.arg, d) for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True) if d is not None)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
            yield node.target.id, node.value


def test_each_shared_default_is_written_once():
    written: dict[str, list[str]] = {what: [] for what in DEFAULTS}
    literal: list[str] = []
    for name, path in sorted(modules().items()):
        tree = ast.parse(path.read_text())
        for what, (value, _) in DEFAULTS.items():
            if any(
                isinstance(n, ast.Constant) and type(n.value) is type(value) and n.value == value
                for n in ast.walk(tree)
            ):
                written[what].append(name)
        literal += [
            f"{name}: {param}"
            for param, default in _defaults(tree)
            if name in SLICERS and param in SLICE_DEFAULTS and isinstance(default, ast.Constant)
        ]
    assert written == {what: [home] for what, (_, home) in DEFAULTS.items()}
    assert literal == []


PICKLERS = {"pickle", "dill", "cloudpickle", "joblib", "shelve", "marshal"}


def unsafe_loads(tree: ast.AST) -> list[str]:
    """What in `tree` could unpickle code: a pickle module imported, torch.load or torchvision's get_state_dict
    without weights_only=True, a numpy load with allow_pickle=True."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = [alias.name for alias in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            found += [name for name in names if name.split(".")[0] in PICKLERS]
        elif isinstance(node, ast.Call):
            flags = {k.arg: getattr(k.value, "value", None) for k in node.keywords}
            loads = ast.unparse(node.func) == "torch.load" or getattr(node.func, "attr", "") == "get_state_dict"
            if (loads and flags.get("weights_only") is not True) or flags.get("allow_pickle") is True:
                found.append(ast.unparse(node))
    return found


def test_every_loader_reads_weights_as_data():
    """Extra safe globals only in `weights.read_network_pickle`, the one exact allow-list."""
    trees = {name: ast.parse(path.read_text()) for name, path in sorted(modules().items())}
    assert {name: unsafe_loads(tree) for name, tree in trees.items() if unsafe_loads(tree)} == {}
    safe_globals = {
        name
        for name, tree in trees.items()
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute) and node.attr in ("safe_globals", "add_safe_globals")
    }
    assert safe_globals == {"handover_cli.perception.weights"}


def test_the_unsafe_load_finder_reads_every_form():
    text = (
        "import pickle\nfrom joblib import load\nimport json\ntorch.load(p)\ntorch.load(p, weights_only=False)\n"
        "torch.load(p, weights_only=True)\nw.get_state_dict(progress=True)\nnp.load(p, allow_pickle=True)\n"
        "np.load(p)\njson.load(f)\n"
    )
    assert unsafe_loads(ast.parse(text)) == [
        "pickle",
        "joblib",
        "torch.load(p)",
        "torch.load(p, weights_only=False)",
        "w.get_state_dict(progress=True)",
        "np.load(p, allow_pickle=True)",
    ]


# a fresh interpreter importing every module, torch and torchvision included (8 s): behind `slow`
@pytest.mark.slow
def test_every_module_imports_in_a_fresh_interpreter():
    # __main__ runs the app when imported; the static walk above covers the order-dependence of one interpreter.
    names = sorted(set(modules()) - {"handover_cli.__main__"})
    script = "import importlib, sys\nfor name in sys.argv[1:]:\n    importlib.import_module(name)\n"
    result = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True)
    assert (result.returncode, result.stderr) == (0, "")


# fresh interpreters running the store-reading commands (5 s): behind `slow`
@pytest.mark.slow
def test_the_commands_that_read_a_feature_store_never_import_torchvision():
    # torchvision (and the torch._dynamo its ops pull in) took about 3 s of every train and eval before
    stages = ["handover_cli.cli", "handover_cli.stages.train", "handover_cli.stages.evaluate", "handover_cli.api"]
    script = f"import sys\nfor name in {stages!r}:\n    __import__(name)\nprint('torchvision' in sys.modules)\n"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert (result.returncode, result.stdout, result.stderr) == (0, "False\n", "")


def test_test_modules_share_helpers_through_conftest_or_helpers_never_through_each_other():
    tests = Path(__file__).parent
    for path in sorted(tests.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [alias.name for alias in node.names] if isinstance(node, ast.Import) else []
            names += [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not [name for name in names if name.startswith("test_")], f"{path.name} imports a test module"


MAX_MODULE_LINES, MAX_FUNCTION_LINES = 450, 60


def test_no_module_is_over_450_lines():
    sizes = {name: len(path.read_text().splitlines()) for name, path in sorted(modules().items())}
    assert {name: n for name, n in sizes.items() if n > MAX_MODULE_LINES} == {}


def long_functions(tree: ast.AST, options_are_signature: bool) -> list[str]:
    """`name (N lines)` of each function (methods and nested ones as `Outer.name`) over `MAX_FUNCTION_LINES`,
    counted from its `def` line to its last line, decorators left out. Where `options_are_signature` (a module of
    `handover_cli/cli/`), a function with a parameter declared `Annotated[...]` (a typer command, an option group)
    counts from its first body statement: its signature is option declarations, its body the code."""

    def visit(node: ast.AST, prefix: str) -> list[str]:
        found = []
        for child in ast.iter_child_nodes(node):
            name = f"{prefix}{getattr(child, 'name', '')}"
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                args = [*child.args.posonlyargs, *child.args.args, *child.args.kwonlyargs]
                options = options_are_signature and any(
                    isinstance(a.annotation, ast.Subscript) and ast.unparse(a.annotation.value) == "Annotated"
                    for a in args
                )
                lines = child.end_lineno - (child.body[0].lineno if options else child.lineno) + 1
                found += [f"{name} ({lines} lines)"] if lines > MAX_FUNCTION_LINES else []
            found += visit(child, f"{name}." if isinstance(child, ast.FunctionDef | ast.ClassDef) else prefix)
        return found

    return visit(tree, "")


def test_no_function_is_over_60_lines():
    found = [
        f"{path.relative_to(ROOT.parent)}::{function}"
        for _, path in sorted(modules().items())
        for function in long_functions(ast.parse(path.read_text()), path.parent.name == "cli")
    ]
    assert not found, "\n".join(f"{long}: split it along a seam that names what each part does" for long in found)


def test_the_long_function_finder_counts_each_kind():
    body = "".join(f"    x{i} = {i}\n" for i in range(59))  # 59 lines: with its def line, a function of 60
    text = (
        f"def short():\n{body}\n"
        f"def long():\n{body}    return 1\n\n"
        f"class C:\n    def method(self):\n{textwrap.indent(body, '    ')}        return 1\n\n"
        f"def command(\n    a: Annotated[int, typer.Option()] = 1,\n):\n{body}    return 1\n\n"
        f"def outer():\n    def inner():\n{textwrap.indent(body, '    ')}        return 1\n"
    )
    assert long_functions(ast.parse(text), options_are_signature=True) == [
        "long (61 lines)",
        "C.method (61 lines)",
        "outer (62 lines)",
        "outer.inner (61 lines)",
    ]
    assert "command (63 lines)" in long_functions(ast.parse(text), options_are_signature=False)


def test_no_module_but_the_registry_decides_by_a_profiles_name():
    """What a profile runs, takes and records is its `perception.profiles.PROFILES` entry: a comparison with a
    profile's name anywhere else (`profile == "realtime"`, `in ("realtime", "yolo")`) special-cases it."""
    from handover_cli.config import PROFILE_NAMES

    def names(node: ast.expr) -> set[str]:
        items = node.elts if isinstance(node, ast.Tuple | ast.List | ast.Set) else [node]
        return {item.value for item in items if isinstance(item, ast.Constant) and item.value in PROFILE_NAMES}

    found = []
    for name, path in sorted(modules().items()):
        if name == "handover_cli.perception.profiles":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare) and any(names(side) for side in [node.left, *node.comparators]):
                found.append(f"{path.relative_to(ROOT.parent)}:{node.lineno}")
    assert not found, f"decide it by the profile's PROFILES entry: {', '.join(found)}"


def documented_options(path: Path) -> set[str]:
    """The options of the command lines in a benchmark's docstring (`.venv/bin/python benchmarks/x.py [--frames 2]`)."""
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    lines = [line for line in doc.splitlines() if f"benchmarks/{path.name}" in line]
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", "\n".join(lines)))


def declared_options(path: Path) -> set[str]:
    """Every string literal starting `--` in the benchmark and the benchmark modules it imports (`standins`)."""
    tree = ast.parse(path.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            imported |= {alias.name for alias in node.names} | {getattr(node, "module", None)}
    sources = [path] + [
        BENCHMARKS / f"{name}.py" for name in imported if name and (BENCHMARKS / f"{name}.py").is_file()
    ]
    return {
        node.value
        for source in sources
        for node in ast.walk(ast.parse(source.read_text()))
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("--")
    }


@pytest.mark.parametrize("path", sorted(BENCHMARKS.glob("*.py")), ids=lambda path: path.name)
def test_every_option_a_benchmarks_docstring_shows_is_one_it_takes(path):
    assert documented_options(path) - declared_options(path) == set()
