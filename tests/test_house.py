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
