"""The one sensor-to-world transform (studyutils.study.geometry)."""

import re
from pathlib import Path

import numpy as np
import pytest

from studyutils.study import geometry

PACKAGE = Path(geometry.__file__).resolve().parents[1]


def _pose(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def test_to_world_by_hand_and_back():
    T = _pose(np.pi / 2, [10.0, 20.0, 5.0])
    p = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 2.0]])
    w = geometry.to_world(p, T)
    np.testing.assert_allclose(w, [[10.0, 21.0, 5.0], [9.0, 20.0, 7.0]], atol=1e-12)
    np.testing.assert_allclose(geometry.to_sensor(w, T), p, atol=1e-12)
    assert geometry.to_world(p.astype(np.float32), T).dtype == np.float64


def test_relative_moves_one_frame_into_another():
    rng = np.random.default_rng(0)
    A, B = _pose(0.3, [5.0, -2.0, 40.0]), _pose(-1.1, [50.0, 8.0, 42.0])
    p = rng.normal(size=(20, 3))
    # a point of frame B expressed in frame A is the same world point
    np.testing.assert_allclose(geometry.to_world(geometry.to_world(p, geometry.relative(A, B)), A),
                               geometry.to_world(p, B), atol=1e-9)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        geometry.to_world(np.zeros((4, 2)), np.eye(4))
    with pytest.raises(ValueError, match="4, 4"):
        geometry.to_sensor(np.zeros((4, 3)), np.eye(3))


def test_no_module_writes_the_transform_inline():
    inline = re.compile(r"@ \w+\[:3, :3\]\.T \+ \w+\[:3, 3\]")
    found = [f"{p.relative_to(PACKAGE)}:{i}" for p in PACKAGE.rglob("*.py") if p.name != "geometry.py"
             for i, line in enumerate(p.read_text().splitlines(), 1) if inline.search(line)]
    assert not found, found
