"""The package's import structure: floors, no circle, the package's own imports at the top.

The floors (studyutils/__init__.py): study -> io -> sim -> recon -> nav -> bench, cli. A module
imports from its own floor or the floors below, never above; no two modules import each other,
directly or through others (at any depth of their code); and the package's own imports sit at
the top of each module, except in ``cli`` and ``bench``, which keep their start-up cheap.
"""

import ast
from pathlib import Path

import pytest

from studyutils.study import paths

PACKAGE = paths.ROOT / "studyutils"
FLOORS = {"study": 0, "io": 1, "sim": 2, "recon": 3, "nav": 4, "bench": 5, "cli": 5, "__main__": 6}
LAZY = ("studyutils.cli", "studyutils.bench")


def _name(path: Path) -> str:
    parts = list(path.relative_to(paths.ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(path: Path) -> list[tuple[str, bool, int]]:
    """(module imported, inside a function?, line) for every import of a studyutils module in ``path``."""
    module = _name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")
                    base = ".".join(parts[:len(parts) - child.level + 1] + ([base] if base else []))
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in child.names]
            for name in names:
                target = _resolve(name) if name.startswith("studyutils") else None
                if target and target not in (module, "studyutils"):
                    out.append((target, in_function, child.lineno))
            visit(child, inner)

    visit(ast.parse(path.read_text()), False)
    return out


GRAPH = {m: _imports(p) for m, p in MODULES.items()}


def _floor(module: str) -> int | None:
    parts = module.split(".")
    return FLOORS.get(parts[1]) if len(parts) > 1 else None


def test_the_graph_is_read():
    assert len(MODULES) > 50 and any(GRAPH.values())
    assert ("studyutils.recon.checkpoint", False) in {(t, f) for t, f, _ in GRAPH["studyutils.recon.methods"]}


def test_no_module_imports_from_a_floor_above_its_own():
    upward = [f"{m}:{line} imports {t}" for m, edges in GRAPH.items() for t, _, line in edges
              if _floor(m) is not None and _floor(t) is not None and _floor(t) > _floor(m)]
    assert not upward, upward


def test_no_import_circle():
    state, stack, circles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted({t for t, _, _ in GRAPH[m]}):
            if state.get(t) == "open":
                circles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in MODULES:
        if m not in state:
            visit(m)
    assert not circles, [" -> ".join(c) for c in circles]


def test_the_packages_own_imports_sit_at_the_top():
    inside = [f"{m}:{line} imports {t}" for m, edges in GRAPH.items()
              if not any(m == lazy or m.startswith(lazy + ".") for lazy in LAZY) for t, in_function, line in edges
              if in_function]
    assert not inside, inside


@pytest.mark.parametrize("source, expected", [
    ("def f():\n    from studyutils.nav import ptm\n", [("studyutils.nav.ptm", True)]),
    ("from ..sim import dataset\n", [("studyutils.sim.dataset", False)]),
    ("import studyutils.recon.train as t\n", [("studyutils.recon.train", False)]),
    ("import numpy\nfrom studyutils import __version__\n", []),
])
def test_the_reader_catches_every_form(tmp_path, source, expected, monkeypatch):
    path = PACKAGE / "recon" / "_probe.py"  # named inside the package so relative imports resolve
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: source if self == path else Path.read_bytes(self).decode())
    assert [(t, f) for t, f, _ in _imports(path)] == expected
