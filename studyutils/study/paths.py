"""Where things live: the repository, data, caches, figures and build outputs.

Every path the package reads or writes comes from here, so that one environment variable moves
it. The variables (all optional):

``STUDYUTILS_DATA_MIRROR``
    A local folder holding copies of the real data files (the layout of the registry, e.g.
    a copy of the files :mod:`studyutils.io.registry` names). Used before any download.
``STUDYUTILS_CACHE_DIR``
    Where downloads and dataset caches go (default ``data/cache`` in the repository).
``STUDYUTILS_FIGURES_DIR``
    Where figures and their JSON numbers go. Unset, the full preset's results go to ``figures/``
    (the committed study) and every other preset's (quick, paper) to ``build/figures``, so that a
    quick run never overwrites the committed full-mode figures.
``STUDYUTILS_SCENES_DIR``
    Where the interactive 3-D scenes go (standalone vtk.js pages, default ``build/scenes``); the
    notebook runner sets it to ``scenes/`` beside the executed notebooks, for the study site.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
"""The repository root (the folder holding ``pyproject.toml``)."""

NOTEBOOKS_DIR = ROOT / "notebooks"
DATA_DIR = ROOT / "data"
CHECKPOINTS_DIR = DATA_DIR / "checkpoints"
BUILD_DIR = ROOT / "build"

ENV_DATA_MIRROR = "STUDYUTILS_DATA_MIRROR"
ENV_CACHE_DIR = "STUDYUTILS_CACHE_DIR"
ENV_FIGURES_DIR = "STUDYUTILS_FIGURES_DIR"
ENV_SCENES_DIR = "STUDYUTILS_SCENES_DIR"


def _env_path(name: str) -> Path | None:
    value = os.environ.get(name, "").strip()
    return Path(value).expanduser().resolve() if value else None


def data_mirror() -> Path | None:
    """The local data mirror named by ``STUDYUTILS_DATA_MIRROR``, or None when unset."""
    return _env_path(ENV_DATA_MIRROR)


def cache_dir() -> Path:
    """Folder for downloads and dataset caches (created on demand)."""
    path = _env_path(ENV_CACHE_DIR) or DATA_DIR / "cache"
    path.mkdir(parents=True, exist_ok=True)
    return path


FIGURES_PRESET = "full"
"""The preset whose results ``figures/`` holds; the other presets write to ``build/figures``."""


def figures_dir(preset: str | None = None) -> Path:
    """Folder for figures and their JSON numbers (created on demand): ``STUDYUTILS_FIGURES_DIR``
    when set, else ``figures/`` for the full preset (and when no preset is named) and
    ``build/figures`` for any other preset."""
    path = _env_path(ENV_FIGURES_DIR)
    if path is None:
        path = ROOT / "figures" if preset in (None, FIGURES_PRESET) else BUILD_DIR / "figures"
    path.mkdir(parents=True, exist_ok=True)
    return path


def scenes_dir() -> Path:
    """Folder for the interactive 3-D scenes (created on demand)."""
    path = _env_path(ENV_SCENES_DIR) or BUILD_DIR / "scenes"
    path.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def atomic_path(dest):
    """A temporary path beside ``dest`` (same suffix, this process's id in its name) that is
    renamed to ``dest`` on success and removed on any error: a killed run never leaves a
    truncated file, and two processes writing the same cache entry at once (the two lanes of
    ``python -m studyutils notebooks --jobs 2``) never write into one temporary file."""
    dest = Path(dest)
    tmp = dest.with_name(f".{dest.stem}.partial-{os.getpid()}{dest.suffix}")
    try:
        yield tmp
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)
