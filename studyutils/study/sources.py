"""Versions of the package's source: a hash of given modules and of every module they import.

A cache or a checkpoint is keyed by the code that made it. :func:`source_version` follows the
imports of given modules (``from studyutils.x import y``, at any depth of their code) through
one another within a package, and hashes the source of every module it reaches, so a new module
enters the version without a hand-kept list: the diffusion model's version is that of
``studyutils.recon`` reached from its pipeline (:mod:`studyutils.recon.checkpoint`), a
dataset's that of every study module the simulator reaches (:mod:`studyutils.sim.dataset`).
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
"""The folder of the ``studyutils`` package."""


def _imported(path: Path, package: str) -> set[str]:
    """The modules of ``package`` that the source at ``path`` imports (at any depth of its code)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == package:
                names |= {f"{package}.{a.name}" for a in node.names}
            elif node.module.startswith(package + "."):
                names.add(node.module)                         # from package.sub import module:
                names |= {f"{node.module}.{a.name}" for a in node.names}   # kept where it is a file
        elif isinstance(node, ast.Import):
            names |= {a.name for a in node.names if a.name.startswith(package + ".")}
    return names


def _module_file(name: str) -> Path:
    """The source file of module ``name`` of the ``studyutils`` package (``__init__.py`` of a subpackage)."""
    path = ROOT.joinpath(*name.split(".")[1:])
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


def source_version(*modules: ModuleType | str, package: str = "studyutils") -> str:
    """Hash (12 hex digits) of the source of ``modules`` (modules or their dotted names) and of
    every module of ``package`` they import, directly or through one another (in name order)."""
    roots = sorted(m if isinstance(m, str) else m.__name__ for m in modules)
    seen, todo = set(), list(roots)
    while todo:
        name = todo.pop()
        if name in seen or not _module_file(name).is_file():
            continue
        seen.add(name)
        todo += sorted(_imported(_module_file(name), package) - seen)
    digest = hashlib.sha256()
    for name in sorted(seen):
        digest.update(_module_file(name).read_bytes())
    return digest.hexdigest()[:12]


__all__ = ["ROOT", "source_version"]
