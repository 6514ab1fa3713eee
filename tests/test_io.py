"""Data registry (hashes, mirror, clear errors) and the real grid loaders."""

import shutil

import numpy as np
import pytest

from studyutils.io import grids, registry
from studyutils.study import paths

needs_data = pytest.mark.skipif(
    paths.data_mirror() is None, reason="STUDYUTILS_DATA_MIRROR not set (make test sets it)"
)


@needs_data
def test_mirror_files_verify():
    for name in registry.REGISTRY:
        path = registry.fetch(name)
        assert path.is_file()


def test_every_entry_has_a_public_address_and_hash():
    for item in registry.REGISTRY.values():
        assert item.url.startswith("https://raw.githubusercontent.com/")
        assert len(item.sha256) == 64 and int(item.sha256, 16) >= 0
        assert " " not in item.url


@needs_data
def test_corrupted_file_is_refused(tmp_path, monkeypatch):
    item = registry.entry("gmt_mb_par_surf")
    fake = tmp_path / item.path
    fake.parent.mkdir(parents=True)
    shutil.copy(paths.data_mirror() / item.path, fake)
    with open(fake, "r+b") as f:  # flip one byte
        f.seek(100)
        byte = f.read(1)
        f.seek(100)
        f.write(bytes([byte[0] ^ 0xFF]))
    monkeypatch.setenv(paths.ENV_DATA_MIRROR, str(tmp_path))
    with pytest.raises(registry.DataError, match="corrupted"):
        registry.fetch("gmt_mb_par_surf")


def test_no_mirror_no_network_names_the_variable_and_address(tmp_path, monkeypatch):
    monkeypatch.setenv(paths.ENV_DATA_MIRROR, str(tmp_path / "empty"))
    monkeypatch.setenv(paths.ENV_CACHE_DIR, str(tmp_path / "cache"))
    item = registry.entry("gmt_mb_par_surf")
    monkeypatch.setattr(registry.pooch, "retrieve", lambda **kw: (_ for _ in ()).throw(OSError("offline")))
    with pytest.raises(registry.DataError) as err:
        registry.fetch("gmt_mb_par_surf")
    assert paths.ENV_DATA_MIRROR in str(err.value) and item.url in str(err.value)


def test_unknown_file_and_grid_fail_clearly():
    with pytest.raises(registry.DataError, match="no data file called"):
        registry.fetch("nope")
    with pytest.raises(ValueError, match="unknown grid"):
        grids.load_grid("nope")


@needs_data
def test_grids_match_their_documentation():
    g = grids.load_grid("navo_jd211")
    assert g.heights.shape == (1478, 1707) and g.resolution_m == (2.0, 2.0)
    assert abs(g.valid_fraction - 0.46) < 0.01
    lo, hi = g.height_range_m
    assert abs(lo + 52.96) < 0.005 and abs(hi + 50.99) < 0.005
    assert g.valid[600:1000, 500:900].all()  # the documented fully valid block
    s = grids.load_grid("gmt_seamounts")
    assert s.heights.shape == (800, 1000) and abs(np.isnan(s.heights).mean() - 0.51) < 0.03
    assert 100 < s.resolution_m[0] < 112 and abs(s.resolution_m[1] - 110.574) < 0.01
    r = grids.load_grid("gmt_ridges")
    assert r.valid.all() and r.resolution_m == (1000.0, 1000.0)
    t = grids.load_grid("topobathy")
    assert t.heights.shape == (91, 120) and t.height_range_m[0] < 0 < t.height_range_m[1]


def test_grid_rejects_bad_input():
    with pytest.raises(ValueError, match="2-D"):
        grids.Grid("x", np.zeros(5), (1.0, 1.0), "1 m", "test")
    with pytest.raises(ValueError, match="no valid cell"):
        grids.Grid("x", np.full((3, 3), np.nan), (1.0, 1.0), "1 m", "test")
