"""Source versions (studyutils.study.sources): which modules a version follows."""

import shutil

import pytest

from studyutils.study import sources


@pytest.fixture()
def package(tmp_path, monkeypatch):
    """A copy of the package to edit, with ``sources.ROOT`` pointing at it."""
    copy = tmp_path / "studyutils"
    shutil.copytree(sources.ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(sources, "ROOT", copy)
    return copy


def _touch(path):
    path.write_text(path.read_text() + "\n# edited\n")


def test_a_dataset_version_follows_every_module_the_simulator_reaches(package):
    before = sources.source_version("studyutils.sim.dataset")
    _touch(package / "sim" / "auv_params.py")             # reached through sim.auv -> sim.vehicle
    after = sources.source_version("studyutils.sim.dataset")
    assert after != before
    _touch(package / "nav" / "cost.py")                   # not reached by the simulator
    assert sources.source_version("studyutils.sim.dataset") == after


def test_a_package_limits_what_is_followed(package):
    before = sources.source_version("studyutils.recon.pipeline", package="studyutils.recon")
    _touch(package / "study" / "config.py")               # outside studyutils.recon: not followed
    assert sources.source_version("studyutils.recon.pipeline", package="studyutils.recon") == before
    _touch(package / "recon" / "sparse.py")
    assert sources.source_version("studyutils.recon.pipeline", package="studyutils.recon") != before
