"""The local-plane yardstick of the denoising diagnostic (recon.diagnostics.local_plane_bound)."""

import numpy as np
import pytest

from studyutils.recon import diagnostics


def _grid(step=0.5, n=60):
    xs = np.arange(n) * step
    x, y = np.meshgrid(xs, xs)
    return np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]


def test_on_a_flat_seabed_the_normal_noise_is_undone():
    # (x, y) noise stays, z noise is removed: ratio near the chi(2) / chi(3) medians' 0.77
    [row] = diagnostics.local_plane_bound(_grid(), [0.1], k=16)
    assert 0.74 < row["ratio"] < 0.85 and row["scale"] > 0.8


def test_noise_far_below_the_seabeds_own_relief_leaves_nothing_to_undo():
    g = _grid()
    g[:, 2] = np.random.default_rng(1).normal(0, 0.2, len(g))   # 0.2 m relief between neighbours
    [row] = diagnostics.local_plane_bound(g, [0.005], k=16)
    assert row["ratio"] > 0.99 and abs(row["scale"]) < 0.05


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        diagnostics.local_plane_bound(np.zeros((10, 2)), [0.1])
