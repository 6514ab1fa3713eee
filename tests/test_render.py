"""Off-screen pyvista rendering gives a real, non-blank image."""

import numpy as np
import pytest

from studyutils.study import render


def _cloud(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 50, (n, 3))
    p[:, 2] = 40 + 2 * np.sin(p[:, 0] / 5)
    return p


def test_point_render_is_not_blank():
    img = render.render_points(_cloud(), window_size=(320, 240))
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # a blank (all white) frame has zero variance; a cloud coloured by height does not
    assert img.std() > 20
    assert (img < 250).any(axis=2).mean() > 0.05  # a good share of the pixels is drawn on


def test_surface_render_and_fixed_camera_repeat():
    x, y = np.linspace(0, 100, 30), np.linspace(0, 60, 20)
    depth = 50 + 3 * np.cos(y[:, None] / 9) * np.sin(x[None, :] / 11)
    a = render.render_surface(x, y, depth, window_size=(320, 240))
    b = render.render_surface(x, y, depth, window_size=(320, 240))
    assert a.std() > 20
    np.testing.assert_array_equal(a, b)  # same input, same camera: the same pixels


def test_bad_clouds_are_refused():
    with pytest.raises(ValueError, match="empty"):
        render.render_points(np.zeros((0, 3)))
    bad = _cloud()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        render.render_points(bad)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        render.render_points(np.zeros((4, 2)))
