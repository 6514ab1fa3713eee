import os

# headless defaults for every test (the Makefile sets the same)
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
os.environ.setdefault("MPLBACKEND", "Agg")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def quick_ur():
    """The quick preset and its URTerrain-like dataset (needs the real seabed grids)."""
    from studyutils.sim import dataset as dsm
    from studyutils.study import config, paths

    if paths.data_mirror() is None:
        pytest.skip("STUDYUTILS_DATA_MIRROR not set")
    cfg = config.get_preset("quick")
    return cfg, dsm.build_dataset(cfg, "ur", progress=False)
