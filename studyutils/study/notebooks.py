"""Run the py:percent notebooks headless through papermill.

A notebook ``notebooks/<stem>.py`` is read with jupytext, given the ``python3`` kernel, and
executed by papermill with its parameters (``QUICK``, ``SEED``, ...) injected after the cell
tagged ``parameters``. The executed ``.ipynb`` goes to ``build/executed/`` (test and quick runs)
or ``build/executed-full/`` (the figures run); figures go wherever ``STUDYUTILS_FIGURES_DIR``
points (``build/figures`` for quick runs, ``figures/`` for the full run).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from studyutils.study import paths

HEADLESS_ENV = {
    "PYVISTA_OFF_SCREEN": "true",
    "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow",
    "MPLBACKEND": "module://matplotlib_inline.backend_inline",
}


def notebook_paths(names: list[str] | None = None) -> list[Path]:
    """The notebooks to run: all ``notebooks/*.py`` in name order, or the named stems."""
    available = sorted(p for p in paths.NOTEBOOKS_DIR.glob("*.py") if not p.name.startswith("_"))
    if not names:
        return available
    by_stem = {p.stem: p for p in available}
    unknown = [n for n in names if Path(n).stem not in by_stem]
    if unknown:
        raise ValueError(f"unknown notebook(s) {unknown}; available: {', '.join(by_stem)}")
    return [by_stem[Path(n).stem] for n in names]


def run_notebook(path: Path, quick: bool, out_dir: Path, figures_dir: Path,
                 parameters: dict | None = None, timeout_s: int = 3600) -> Path:
    """Execute one notebook; returns the path of the executed ``.ipynb``.

    Raises ``papermill.PapermillExecutionError`` (with the failing cell) if a cell raises.
    """
    import jupytext
    import papermill

    nb = jupytext.read(path)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    out_dir.mkdir(parents=True, exist_ok=True)
    figures_dir.mkdir(parents=True, exist_ok=True)
    output = out_dir / f"{path.stem}.ipynb"
    params = {"QUICK": bool(quick), **(parameters or {})}
    env_before = {k: os.environ.get(k) for k in (*HEADLESS_ENV, paths.ENV_FIGURES_DIR)}
    os.environ.update(HEADLESS_ENV)
    os.environ[paths.ENV_FIGURES_DIR] = str(figures_dir)
    try:
        papermill.execute_notebook(
            nb, str(output), parameters=params, kernel_name="python3", language="python",
            cwd=str(paths.NOTEBOOKS_DIR), execution_timeout=timeout_s, progress_bar=False,
        )
    finally:
        for key, value in env_before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return output


def run_all(quick: bool, names: list[str] | None = None, parameters: dict | None = None) -> list[tuple[str, float]]:
    """Run notebooks in order, printing progress; returns ``[(stem, seconds)]``."""
    figures = paths.BUILD_DIR / "figures" if quick else paths.figures_dir()
    executed = paths.BUILD_DIR / ("executed" if quick else "executed-full")
    mode = "quick" if quick else "full"
    todo = notebook_paths(names)
    print(f"running {len(todo)} notebook(s) in {mode} mode; figures -> {figures}, executed -> {executed}", flush=True)
    timings = []
    for i, path in enumerate(todo, 1):
        start = time.perf_counter()
        print(f"[{i}/{len(todo)}] {path.name} ...", flush=True)
        run_notebook(path, quick, executed, figures, parameters)
        took = time.perf_counter() - start
        timings.append((path.stem, took))
        print(f"[{i}/{len(todo)}] {path.name} done in {took:.1f} s", flush=True)
    return timings
