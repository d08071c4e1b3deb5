"""The import rules of docs/architecture.md, read from the source of every module.

- control/ (the brain) imports nothing of sim/ or app/;
- sim/ (the body) imports nothing of control/ or app/;
- app/web and app/viewer import nothing of sim/ or control/: they reach the body and
  the brain only through app/core and app/runtime;
- app/ has no import cycles;
- inside app/ the layers point one way (docs/architecture.md#layers): core imports no other
  part of app/; runtime imports only core; robot imports core and runtime; viewer imports
  core, runtime and robot; web may import all of them; the command line sits on top.

Each module's source is parsed and its whole syntax tree walked. That finds every import
statement (at module level, inside functions, under ``if TYPE_CHECKING:``, relative or
absolute) and every ``importlib.import_module("...")`` or ``__import__("...")`` with a
literal name. Nothing is imported to check it, so a module that fails to import is still
checked.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("app", "sim", "control")


@dataclass(frozen=True)
class Import:
    module: str  # the importing module, dotted
    target: str  # the module it imports, dotted, resolved against the tree
    line: int
    at_import_time: bool  # runs when the module is imported (not in a function or TYPE_CHECKING)

    def __str__(self) -> str:
        return f"{self.module} (line {self.line}) imports {self.target}"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found[module_name(path)] = path
    return found


MODULES = all_modules()


def resolve(name: str) -> str:
    """The longest prefix of ``name`` that is a module or package of the tree (or ``name``)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in MODULES:
            return candidate
    return name


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(module: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    here = module.split(".") if is_package else module.split(".")[:-1]
    found: list[Import] = []

    def visit(node: ast.AST, at_import_time: bool) -> None:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            at_import_time = False
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, False)
            for child in node.orelse:
                visit(child, at_import_time)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.append(Import(module, resolve(alias.name), node.lineno, at_import_time))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)] if node.level > 1 else here
                prefix = ".".join([*base, node.module] if node.module else base)
            else:
                prefix = node.module or ""
            for alias in node.names:
                # ``from pkg import sub`` imports the module pkg.sub when there is one.
                target = f"{prefix}.{alias.name}"
                found.append(Import(module, resolve(target) if target in MODULES else
                                    resolve(prefix), node.lineno, at_import_time))
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name) and node.func.id == "__import__"))):
            found.append(Import(module, resolve(node.args[0].value), node.lineno, False))
        for child in ast.iter_child_nodes(node):
            visit(child, at_import_time)

    visit(tree, True)
    return found


IMPORTS = {name: imports_of(name, path) for name, path in MODULES.items()}


def within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def violations(importer: str, forbidden: tuple[str, ...]) -> list[str]:
    return [str(imp) for name, imps in IMPORTS.items() if within(name, importer)
            for imp in imps if any(within(imp.target, f) for f in forbidden)]


def test_every_package_has_modules_to_check():
    for package in ("control", "sim", "app", "app.core", "app.runtime", "app.robot", "app.web",
                    "app.viewer"):
        assert any(within(m, package) for m in MODULES), package


@pytest.mark.parametrize("importer,forbidden", [
    ("control", ("sim", "app")),
    ("sim", ("control", "app")),
    ("app.web", ("sim", "control")),
    ("app.viewer", ("sim", "control")),
], ids=["control-not-sim-or-app", "sim-not-control-or-app", "web-not-sim-or-control",
        "viewer-not-sim-or-control"])
def test_import_rule(importer, forbidden):
    bad = violations(importer, forbidden)
    assert not bad, f"{importer} must import nothing of {' or '.join(forbidden)}:\n" + "\n".join(bad)


CLI = ("app.cli", "app.cli_sweep")


@pytest.mark.parametrize("importer,forbidden", [
    ("app.core", ("app.runtime", "app.robot", "app.web", "app.viewer", *CLI)),
    ("app.runtime", ("app.robot", "app.web", "app.viewer", *CLI)),
    ("app.robot", ("app.web", "app.viewer", *CLI)),
    ("app.viewer", ("app.web", *CLI)),
    ("app.web", CLI),
], ids=["core", "runtime", "robot", "viewer", "web"])
def test_the_layers_of_app_point_one_way(importer, forbidden):
    bad = violations(importer, forbidden)
    assert not bad, f"{importer} must import nothing of {', '.join(forbidden)}:\n" + "\n".join(bad)


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), plus self-loops."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in edges.get(v, ()):
                out.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    return out


def app_graph(at_import_time_only: bool) -> dict[str, set[str]]:
    return {
        name: {imp.target for imp in imps
               if within(imp.target, "app") and imp.target != name
               and (imp.at_import_time or not at_import_time_only)}
        for name, imps in IMPORTS.items() if within(name, "app")
    }


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("at_import_time_only", [True, False],
                         ids=["module-level-imports", "every-import-including-deferred"])
def test_app_has_no_import_cycles(at_import_time_only):
    """No cycle among app/'s modules, neither one that runs at import time nor one hidden
    by importing inside a function (a deferred import is still a dependency)."""
    found = cycles(app_graph(at_import_time_only))
    assert not found, ("modules of app/ that import each other, in a cycle:\n"
                       + "\n".join(", ".join(c) for c in found))
