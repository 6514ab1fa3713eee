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


def test_a_fixed_extent_gives_one_view_for_different_clouds():
    full = _cloud()
    part = full[full[:, 0] < 25]  # half the scene: its own bounds would move the camera
    a = render.render_points(full, window_size=(320, 240), clim=(-45, -35), extent=full)
    b = render.render_layers([{"points": full}, {"points": part, "color": "red"}], window_size=(320, 240),
                             clim=(-45, -35), extent=full)
    own = render.render_points(part, window_size=(320, 240), clim=(-45, -35))
    fixed = render.render_points(part, window_size=(320, 240), clim=(-45, -35), extent=full)
    drawn = lambda img: (img < 250).any(axis=2)  # noqa: E731
    # with the extent fixed, the half cloud covers a subset of the full cloud's pixels
    assert (drawn(fixed) & ~drawn(a)).mean() < 0.01
    assert (drawn(own) & ~drawn(a)).mean() > 0.05  # its own camera zooms in: not a subset
    assert b.std() > 20
