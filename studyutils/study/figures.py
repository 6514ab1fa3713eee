"""Save a figure and the numbers behind it, with provenance.

Every figure goes through :func:`save_figure`: ``<figures_dir>/<stem>.png`` and, beside it,
``<stem>.json`` holding the numbers the figure shows plus where they came from (package
versions, git commit, preset, seed, config hash, machine). Tables go through
:func:`save_numbers` alone.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from studyutils.study import paths
from studyutils.study.config import StudyConfig, config_hash, to_dict

PACKAGES = (
    "numpy", "scipy", "torch", "open3d-cpu", "pyvista", "vtk", "matplotlib", "diffusers",
    "spconv", "octomap-python", "gpytorch", "pooch", "h5py", "papermill", "jupytext",
)


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=paths.ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _outputs_excluded() -> list[str]:
    """git pathspecs that leave the figures folder out, when it lies inside the repository."""
    try:
        rel = paths.figures_dir().resolve().relative_to(paths.ROOT.resolve())
    except ValueError:
        return []
    return [f":(exclude){rel.as_posix()}"]


def package_versions(names=PACKAGES) -> dict[str, str | None]:
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else the platform's processor string), so
    that a timing says which processor gave it; None when neither says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() or None
    except OSError:
        pass
    return platform.processor() or None


def provenance(cfg: StudyConfig | None = None) -> dict:
    """Where a result came from: code, environment, machine, preset and seed.

    ``git_dirty`` says whether the code differs from ``git_commit``: the figures folder itself is
    left out (a run of every notebook rewrites it as it goes, which is not a change of the code).
    """
    status = _git("status", "--porcelain", "--", ".", *_outputs_excluded())
    info = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": bool(status) if status is not None else None,
        "python": platform.python_version(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
        "threads": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")},
        "packages": package_versions(),
    }
    if cfg is not None:
        info.update(preset=cfg.preset, seed=cfg.seed, config_hash=config_hash(cfg), config=to_dict(cfg))
    return info


def _plain(value: Any) -> Any:
    """JSON-safe copy: numpy scalars and arrays to Python, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def _folder(folder: Path | None, cfg: StudyConfig | None) -> Path:
    """Where a result goes: ``folder`` when given, else the figures folder of ``cfg``'s preset."""
    return Path(folder) if folder else paths.figures_dir(cfg.preset if cfg is not None else None)


def save_numbers(stem: str, numbers: dict, cfg: StudyConfig | None = None, folder: Path | None = None) -> Path:
    """Write ``<stem>.json`` (numbers + provenance) to the figures folder of ``cfg``'s preset (or
    ``folder``); returns its path."""
    if not stem or "/" in stem:
        raise ValueError(f"a figure stem is a plain file name without extension, got {stem!r}")
    path = _folder(folder, cfg) / f"{stem}.json"
    payload = {"stem": stem, "numbers": _plain(numbers), "provenance": provenance(cfg)}
    with paths.atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")
    return path


def save_figure(fig, stem: str, numbers: dict, cfg: StudyConfig | None = None, dpi: int = 120,
                folder: Path | None = None) -> Path:
    """Save a matplotlib figure as ``<stem>.png`` with its numbers in ``<stem>.json``.

    Returns the PNG path; the figure stays open (a notebook still shows it).
    """
    save_numbers(stem, numbers, cfg, folder)
    path = _folder(folder, cfg) / f"{stem}.png"
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path


def save_image(image: np.ndarray, stem: str, numbers: dict, cfg: StudyConfig | None = None) -> Path:
    """Save an RGB(A) image array (e.g. a pyvista screenshot) as ``<stem>.png`` plus its JSON."""
    import matplotlib.image as mpimg

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3|4) image, got shape {image.shape}")
    save_numbers(stem, numbers, cfg)
    path = _folder(None, cfg) / f"{stem}.png"
    mpimg.imsave(path, image)
    return path


def load_numbers(stem: str, folder: Path | None = None) -> dict:
    """Read back the numbers of ``<stem>.json``."""
    path = (folder or paths.figures_dir()) / f"{stem}.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist; run the notebook that writes {stem!r} first")
    return json.loads(path.read_text())["numbers"]


def save_animation(animation, stem: str, fps: float = 4.0, dpi: int = 80, folder: Path | None = None,
                   cfg: StudyConfig | None = None) -> Path:
    """Write a ``matplotlib.animation.Animation`` as ``<stem>.gif`` (Pillow) beside the figures.

    The GIF has no JSON of its own: save its numbers with the figure it animates. Returns the path.
    """
    from matplotlib.animation import PillowWriter

    if not stem or "/" in stem:
        raise ValueError(f"a figure stem is a plain file name without extension, got {stem!r}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    path = _folder(folder, cfg) / f"{stem}.gif"
    animation.save(path, writer=PillowWriter(fps=fps), dpi=dpi)
    return path


COMMITTED_DIR = paths.ROOT / "figures"
"""The figures a full ``make figures`` run committed (whatever ``STUDYUTILS_FIGURES_DIR`` says)."""


def committed(notebook: str, folder: Path | None = None) -> list[Path]:
    """The committed PNGs of ``notebook`` (``<notebook>.png`` and ``<notebook>_*.png``), in order."""
    folder = Path(folder or COMMITTED_DIR)
    first = folder / f"{notebook}.png"
    return ([first] if first.is_file() else []) + sorted(folder.glob(f"{notebook}_*.png"))
