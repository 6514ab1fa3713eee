"""Run the py:percent notebooks headless through papermill.

A notebook ``notebooks/<stem>.py`` is read with jupytext, given the ``python3`` kernel, and
executed by papermill with its parameters (``QUICK``, ``SEED``, ...) injected after the cell
tagged ``parameters``. The executed ``.ipynb`` goes to ``build/executed/`` (test and quick runs)
or ``build/executed-full/`` (the figures run); figures go wherever ``STUDYUTILS_FIGURES_DIR``
points (``build/figures`` for quick runs, ``figures/`` for the full run).

:func:`run_all` runs them one after the other, or in ``jobs`` lanes (one process and one torch
thread each: the study's numerics are single-threaded, so two lanes use a 2-core machine's
second core). The lanes follow :data:`AFTER` (a notebook that reuses another's cached
reconstructions, or reads its JSON, starts after it) and :data:`ALONE` (the notebooks that time
the modules run with nothing beside them), and take the longest notebooks first
(:data:`COST_HINT_S`). The simulated datasets are built once before the lanes start, so two
lanes never simulate the same one (the CLI passes that step in: ``study`` imports nothing
from the layers above it).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from studyutils.study import figures, paths

RUN_RECORD = "make_figures"
"""The figures folder's record of the last full run of every notebook (``make figures``)."""

RUN_TARGET_S = 1800.0
"""Wall time the whole study aims at on 2 cores with nothing cached (30 min)."""

HEADLESS_ENV = {
    "PYVISTA_OFF_SCREEN": "true",
    "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow",
    "MPLBACKEND": "module://matplotlib_inline.backend_inline",
}


class NotebooksFailed(RuntimeError):
    """A parallel run's notebook failed (its log, in ``build/logs/notebooks/``, has the cell)."""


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


CELL_TIMEOUT_S = 4 * 3600
"""The longest one cell may run: with nothing cached, the temporal-context benchmark's scoring
cell (GP on the union of 5 frames) ran past a one-hour limit on 2 cores shared with another
notebook, so an hour is too little for a fresh clone's `make figures`."""


def run_notebook(path: Path, quick: bool, out_dir: Path, figures_dir: Path,
                 parameters: dict | None = None, timeout_s: int = CELL_TIMEOUT_S) -> Path:
    """Execute one notebook; returns the path of the executed ``.ipynb``. ``timeout_s``: the
    longest a cell may run (:data:`CELL_TIMEOUT_S`).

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
    env_before = {k: os.environ.get(k) for k in (*HEADLESS_ENV, paths.ENV_FIGURES_DIR, paths.ENV_SCENES_DIR)}
    os.environ.update(HEADLESS_ENV)
    os.environ[paths.ENV_FIGURES_DIR] = str(figures_dir)
    os.environ[paths.ENV_SCENES_DIR] = str(out_dir / "scenes")  # the site embeds them beside the notebook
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


AFTER = {
    "tab2_ablation": ("tab1_reconstruction", "temporal_context"),  # cached test frames: Table I's Ours / LiDiff,
                                                                   # the context benchmark's sparse ones
    "crossdataset": ("tab1_reconstruction",),             # Table I's cached RMTerrain-like Ours and GP
    "tab1_diagnostics": ("tab1_reconstruction",),         # Table I's cached test reconstructions (pre-training check)
    "fig09_layer_errors": ("fig07_fig08_global_ptm",),     # the navigation tile's reconstructions
    "tab3_fig10_planning": ("fig07_fig08_global_ptm",),
    "closed_loop": ("tab4_runtime",),                      # reads tab4's fast sampler setting
    "closed_loop_missions": ("tab4_runtime",),
    "distilled_sampler": ("tab1_reconstruction", "temporal_context"),  # their cached test frames of Ours
}
"""Notebook -> the notebooks it waits for in a parallel run (when both are in the run)."""

ALONE = ("tab4_runtime", "closed_loop", "closed_loop_missions")
"""The notebooks whose numbers are timings: in a parallel run nothing runs beside them."""

COST_HINT_S = {
    "tab1_reconstruction": 1500, "tab1_diagnostics": 900, "tab2_ablation": 904, "fig07_fig08_global_ptm": 776, "fig06_sensitivity": 610,
    "fig09_layer_errors": 406, "tab4_runtime": 362, "crossdataset": 349, "closed_loop": 326,
    "fig05_realworld": 281, "fig04_qualitative": 159, "tab3_fig10_planning": 113, "fig02_local_diffusion": 64,
    "fig00_dataset": 39, "fig00_seabed_sources": 18, "temporal_context": 4440,
    "closed_loop_missions": 2710, "distilled_sampler": 1499,
}
"""Full-mode seconds of each notebook run alone (measured, README); only their order matters:
a parallel run starts the longest ready notebook first."""


def schedule(stems: list[str], jobs: int) -> list[list[str]]:
    """The order :func:`run_all` starts ``stems`` in with ``jobs`` lanes, simulated with
    :data:`COST_HINT_S` (for the docs and the tests): ``[[stems started together], ...]``
    waves, each wave's notebooks starting as lanes free up. A list of single stems when
    ``jobs == 1`` (name order, as the sequential run)."""
    if jobs <= 1:
        return [[s] for s in stems]
    t, running, order = 0.0, {}, []
    pending = list(stems)
    while pending or running:
        started = []
        while True:
            nxt = _next_ready(pending, running, jobs)
            if nxt is None:
                break
            pending.remove(nxt)
            running[nxt] = t + COST_HINT_S.get(nxt, 60)
            started.append(nxt)
        if started:
            order.append(started)
        t = min(running.values())
        for stem in [k for k, v in running.items() if v <= t]:
            running.pop(stem)
    return order


def _next_ready(pending: list[str], running, jobs: int) -> str | None:
    """The notebook to start now, or None: a free lane, its AFTER done (or not in this run), and
    ALONE respected (an ALONE notebook starts on an idle machine; nothing starts beside one)."""
    if len(running) >= jobs or any(r in ALONE for r in running):
        return None
    ready = [s for s in pending if all(d not in pending and d not in running for d in AFTER.get(s, ()))]
    others = [s for s in ready if s not in ALONE]
    if others:  # the timing notebooks go last, on an idle machine
        return max(others, key=lambda s: (COST_HINT_S.get(s, 60), s))
    ready = [s for s in ready if not running]
    return min(ready, key=ALONE.index) if ready else None


def run_all(quick: bool, names: list[str] | None = None, parameters: dict | None = None,
            jobs: int = 1, prepare=None) -> list[tuple[str, float]]:
    """Run notebooks, printing progress; returns ``[(stem, seconds)]`` in the order they finished.

    ``jobs`` > 1: that many lanes, each notebook in its own ``python -m studyutils notebooks``
    process (log in ``build/logs/notebooks/``), following :data:`AFTER` and :data:`ALONE`, after
    ``prepare()`` (the CLI's: build the shared simulated datasets, so that two lanes never
    simulate the same one). The first failure stops new starts; the running ones finish, then
    :class:`NotebooksFailed` names it.
    """
    figures = paths.BUILD_DIR / "figures" if quick else paths.figures_dir()
    executed = paths.BUILD_DIR / ("executed" if quick else "executed-full")
    mode = "quick" if quick else "full"
    todo = notebook_paths(names)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    lanes = f" in {jobs} lanes" if jobs > 1 and len(todo) > 1 else ""
    print(f"running {len(todo)} notebook(s) in {mode} mode{lanes}; figures -> {figures}, executed -> {executed}",
          flush=True)
    if lanes:
        return _run_lanes([p.stem for p in todo], quick, parameters, jobs, prepare)
    timings = []
    for i, path in enumerate(todo, 1):
        start = time.perf_counter()
        print(f"[{i}/{len(todo)}] {path.name} ...", flush=True)
        run_notebook(path, quick, executed, figures, parameters)
        took = time.perf_counter() - start
        timings.append((path.stem, took))
        print(f"[{i}/{len(todo)}] {path.name} done in {took:.1f} s", flush=True)
    return timings


def _check_parameters(parameters: dict | None) -> None:
    extra = set(parameters or {}) - {"SEED", "QUICK"}
    if extra:
        raise ValueError(f"a parallel run passes SEED only, not {sorted(extra)}; run with jobs=1")


def _command(stem: str, quick: bool, parameters: dict | None) -> list[str]:
    """One lane's process: the sequential runner on one notebook."""
    _check_parameters(parameters)
    cmd = [sys.executable, "-m", "studyutils", "notebooks", stem] + (["--quick"] if quick else [])
    if parameters and "SEED" in parameters:
        cmd += ["--seed", str(int(parameters["SEED"]))]
    return cmd


def _run_lanes(stems: list[str], quick: bool, parameters: dict | None, jobs: int,
               prepare=None) -> list[tuple[str, float]]:
    _check_parameters(parameters)  # before anything runs
    start = time.perf_counter()
    if prepare is not None:
        prepare()
        print(f"shared datasets ready in {time.perf_counter() - start:.1f} s", flush=True)
    logs = paths.BUILD_DIR / "logs" / "notebooks"
    logs.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    pending, running, done, timings, failed = list(stems), {}, set(), [], []
    n = len(stems)
    try:
        while pending or running:
            while not failed and (stem := _next_ready(pending, running, jobs)) is not None:
                pending.remove(stem)
                cmd = _command(stem, quick, parameters)
                log = open(logs / f"{stem}{'_quick' if quick else ''}.log", "w")
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=paths.ROOT,
                                        start_new_session=True)  # its own group: the kernel goes with it
                running[stem] = (proc, time.perf_counter(), log)
                print(f"      {stem} started, {len(running)} running (log build/logs/notebooks/{Path(log.name).name})",
                      flush=True)
            if failed and not running:
                break
            time.sleep(0.5)
            for stem, (proc, began, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                log.close()
                running.pop(stem)
                done.add(stem)
                took = time.perf_counter() - began
                if proc.returncode == 0:
                    timings.append((stem, took))
                    print(f"[{len(done)}/{n}] {stem} done in {took:.1f} s", flush=True)
                else:
                    failed.append(stem)
                    tail = Path(log.name).read_text().strip().splitlines()[-1:] or ["(no output)"]
                    print(f"[{len(done)}/{n}] {stem} FAILED after {took:.1f} s: {tail[0]}", flush=True)
    finally:  # interrupted (or an error here): no notebook process, nor its kernel, outlives the run
        for proc, _, log in running.values():
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            log.close()
    if failed:
        raise NotebooksFailed(f"notebook(s) failed: {', '.join(failed)} (logs in {logs}); "
                           f"not started: {', '.join(pending) or 'none'}")
    print(f"wall time {time.perf_counter() - start:.1f} s in {jobs} lanes", flush=True)
    return timings


def cached_files() -> int:
    """Files in the cache folder now (datasets, baselines' and models' reconstructions, downloads):
    0 on a fresh clone, so a run record can say whether it started from nothing."""
    return sum(1 for p in paths.cache_dir().rglob("*") if p.is_file())


def write_run_record(timings: list[tuple[str, float]], wall_s: float, jobs: int, cached_at_start: int) -> Path:
    """``figures/make_figures.json``: the wall time of a full run of every notebook, each
    notebook's time (in the order they finished), the lanes, how many cache files the run found,
    and (in the provenance) the commit and the machine. It meets :data:`RUN_TARGET_S` only when
    the run started with nothing cached."""
    return figures.save_numbers(RUN_RECORD, {
        "wall_s": wall_s, "jobs": jobs, "notebooks_s": dict(timings),
        "notebook_sum_s": sum(t for _, t in timings), "cache_files_at_start": cached_at_start,
        "nothing_cached": cached_at_start == 0, "target_s": RUN_TARGET_S,
        "meets_target": bool(cached_at_start == 0 and wall_s <= RUN_TARGET_S),
        "processor": figures.cpu_model(),
    })
