"""Determinism: one notebook, run twice in quick mode, writes the same numbers.

``fig02_local_diffusion`` runs the forward process, the reverse sampler with and without
guidance, the attention maps and the density section from seeded generators (no result cache):
every number in its JSON files must agree between two runs, timings aside.
"""

import json
import math
import re

import pytest

from studyutils.study.notebooks import notebook_paths, run_notebook
from studyutils.recon.checkpoint import shipped_checkpoint

NOTEBOOK = "fig02_local_diffusion"
TIMING = re.compile(r"(^|_)(s|ms|sec|seconds|time|took|elapsed|wall)(_|$)")


def _numbers(value, path=""):
    """Flatten a JSON value to {path: leaf}, leaving out timing fields."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not TIMING.search(str(k)):
                out.update(_numbers(v, f"{path}/{k}"))
        return out
    if isinstance(value, list):
        out = {}
        for i, v in enumerate(value):
            out.update(_numbers(v, f"{path}[{i}]"))
        return out
    return {path: value}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return a == b


@pytest.mark.notebook
@pytest.mark.skipif(not shipped_checkpoint("ur", "ours", "quick").is_file(), reason="no quick checkpoint")
def test_notebook_numbers_repeat(tmp_path):
    (path,) = notebook_paths([NOTEBOOK])
    runs = []
    for name in ("a", "b"):
        figures = tmp_path / name
        run_notebook(path, quick=True, out_dir=tmp_path / f"executed_{name}", figures_dir=figures)
        runs.append({p.name: _numbers(json.loads(p.read_text())["numbers"]) for p in sorted(figures.glob("*.json"))})
    assert runs[0].keys() == runs[1].keys() and len(runs[0]) >= 3, sorted(runs[0])
    differ = [(f, k, runs[0][f][k], runs[1][f].get(k)) for f in runs[0] for k in runs[0][f]
              if not _same(runs[0][f][k], runs[1][f].get(k))]
    assert not differ, f"{len(differ)} numbers differ between two runs, e.g. {differ[:5]}"
    assert sum(len(v) for v in runs[0].values()) > 20  # the comparison covered real numbers
