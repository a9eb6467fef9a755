"""The house rules that a reader relies on, checked on the source: no module imports
another's private names, no import circles, and no module grows past what one reader
holds at once."""

from __future__ import annotations

import ast
from pathlib import Path

from locations import ROOT

FOLDERS = {"daemon": "crackwatch.daemon", "drivers": "crackwatch.drivers", "sim": "crackwatch.sim"}
MAX_MODULE_LINES = 600


def modules() -> dict[str, Path]:
    """Every module of the distribution by its import name."""
    found = {}
    for folder, package in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if "migrations" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join((package, *parts))] = path
    return found


def imports_of(path: Path, name: str) -> list[tuple[str, list[str]]]:
    """(module, names) imported anywhere in the module: an import inside a function
    closes a circle as surely as one at the top."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            out.append((base, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names)
    return out


def test_no_module_imports_a_private_name_of_another():
    offenders = []
    for name, path in modules().items():
        for module, names in imports_of(path, name):
            if module.startswith("crackwatch") and module != name:
                offenders += [f"{name}: {module}.{n}" for n in names if n.startswith("_")]
    assert offenders == []


def test_there_is_no_import_circle():
    known = modules()
    graph = {
        name: {m for m, _ in imports_of(path, name) if m in known and m != name}
        for name, path in known.items()
    }
    for name, path in known.items():
        for module, names in imports_of(path, name):
            graph[name] |= {f"{module}.{n}" for n in names if f"{module}.{n}" in known}
    state: dict[str, int] = {}
    circles = []

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                circles.append(" -> ".join([*trail[trail.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt, [*trail, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert circles == []


def test_no_module_is_longer_than_a_reader_holds():
    long = {
        name: n
        for name, path in modules().items()
        if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert long == {}


MAX_FUNCTION_LINES = 80
# Functions let past MAX_FUNCTION_LINES, each with the reason. An entry whose function
# is gone or has come under the limit fails the test too, so the list only shrinks.
LONG_FUNCTIONS = {
    # Benchmark drivers written while this check was being added; to be split.
    "benchmarks/bench_serve.py::generate",
    "benchmarks/bench_store_pg.py::load_pg",
}


def function_lengths() -> dict[str, int]:
    """Lines of every function in the source, the benchmarks and the tests."""
    lengths = {}
    for folder in (*FOLDERS, "benchmarks", "tests"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "migrations" not in path.parts:
                lengths |= lengths_in(path.read_text(), path.relative_to(ROOT).as_posix())
    return lengths


def lengths_in(source: str, where: str) -> dict[str, int]:
    """Lines of each function of `source` (def line to its last line; methods and nested
    functions too, each on its own) by where::qualified name."""
    lengths = {}
    stack: list[tuple[ast.AST, str]] = [(ast.parse(source), "")]
    while stack:
        node, prefix = stack.pop()
        for child in ast.iter_child_nodes(node):
            name = prefix
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{prefix}{child.name}."
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                assert child.end_lineno is not None
                lengths[f"{where}::{name[:-1]}"] = child.end_lineno - child.lineno + 1
            stack.append((child, name))
    return lengths


def test_no_function_is_longer_than_a_reader_holds():
    long = {name: n for name, n in function_lengths().items() if n > MAX_FUNCTION_LINES}
    assert {name: n for name, n in long.items() if name not in LONG_FUNCTIONS} == {}
    assert LONG_FUNCTIONS - set(long) == set(), "no longer long: take it off LONG_FUNCTIONS"


def test_function_lengths_count_methods_and_nested_functions_whole():
    source = "class A:\n    def f(self):\n        def g():\n" + "            pass\n" * 90
    source += "\n\nasync def h():\n    pass\n"
    assert lengths_in(source, "x.py") == {"x.py::A.f": 92, "x.py::A.f.g": 91, "x.py::h": 2}
