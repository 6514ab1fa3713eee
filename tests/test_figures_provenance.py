"""The committed figures are tied to a commit: every JSON in figures/ names a commit in the
history and was made from a clean tree (a reproducible study promises this)."""

import json
import shutil
import subprocess

import pytest

from studyutils.study import paths

FIGURES = sorted((paths.ROOT / "figures").glob("*.json"))


def _git(*args):
    return subprocess.run(["git", *args], cwd=paths.ROOT, capture_output=True, text=True)


@pytest.mark.skipif(shutil.which("git") is None or _git("rev-parse", "HEAD").returncode != 0,
                    reason="not a git checkout")
def test_every_committed_figure_names_a_clean_commit_in_the_history():
    assert FIGURES, "figures/ holds no JSON"
    dirty, unknown = [], []
    for path in FIGURES:
        prov = json.loads(path.read_text()).get("provenance", {})
        if prov.get("git_dirty") is not False:
            dirty.append(path.name)
        commit = prov.get("git_commit")
        if not commit or _git("cat-file", "-e", f"{commit}^{{commit}}").returncode != 0:
            unknown.append(path.name)
    assert not dirty, f"made from a dirty tree: {dirty}"
    assert not unknown, f"name no commit of this history: {unknown}"

