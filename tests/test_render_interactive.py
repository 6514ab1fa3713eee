"""Interactive 3-D views: off by default and under papermill, the trame backend when switched on.

The static path must give the pixels of ``render_layers`` exactly (the saved figures come from
it); the interactive path builds the same scene and hands it to pyvista's trame backend. The
last test starts a real trame server headless (in a subprocess: trame patches asyncio) and
fetches the page that the notebook's iframe loads.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from studyutils.study import render

SIZE = (320, 240)


def _layers(seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 50, (2000, 3))
    p[:, 2] = 40 + 2 * np.sin(p[:, 0] / 5)
    x, y = np.linspace(0, 50, 25), np.linspace(0, 50, 20)
    depth = 44 + np.cos(y[:, None] / 9) * np.sin(x[None, :] / 11)
    depth[2:5, 3:6] = np.nan  # hidden cells take the threshold branch
    return [{"surface": (x, y, depth), "opacity": 0.8}, {"points": p, "point_size": 2.0},
            {"points": p[::50], "color": "red", "point_size": 5.0}]


KWARGS = dict(camera=render.Camera(azimuth_deg=-30, elevation_deg=40, z_exaggeration=2.0), window_size=SIZE,
              title="interactive test", scalar_bar="height (m)")


@pytest.fixture
def switch_off(monkeypatch):
    monkeypatch.delenv(render.ENV_INTERACTIVE, raising=False)
    monkeypatch.delenv("JPY_SESSION_NAME", raising=False)


@pytest.fixture
def switch_on(monkeypatch):
    monkeypatch.setenv(render.ENV_INTERACTIVE, "1")
    monkeypatch.setenv("JPY_SESSION_NAME", "/work/notebooks/fig04_qualitative.ipynb")  # as JupyterLab sets it


def test_the_switch_needs_the_variable_and_a_jupyterlab_kernel(monkeypatch, switch_off):
    assert not render.interactive_enabled()  # the default: off
    monkeypatch.setenv(render.ENV_INTERACTIVE, "1")
    assert not render.interactive_enabled()  # exported, but a papermill kernel (no JPY_SESSION_NAME)
    monkeypatch.setenv("JPY_SESSION_NAME", "/tmp/a.ipynb")
    assert render.interactive_enabled()
    for value in ("0", "", "true"):
        monkeypatch.setenv(render.ENV_INTERACTIVE, value)
        assert not render.interactive_enabled(), value


def test_static_path_gives_the_pixels_of_render_layers(switch_off):
    reference = render.render_layers(_layers(), **KWARGS)
    assert reference.std() > 20  # a real scene, not a blank frame
    np.testing.assert_array_equal(render.show_layers(_layers(), **KWARGS), reference)
    pl = render.build_plotter(_layers(), **KWARGS)  # the one scene builder behind both
    try:
        np.testing.assert_array_equal(np.asarray(pl.screenshot(return_img=True)), reference)
    finally:
        pl.close()


def test_off_without_static_renders_nothing_and_says_how_to_turn_it_on(monkeypatch, capsys, switch_off):
    def no_scene(*args, **kwargs):
        raise AssertionError("a scene was built while interactive views are off")

    monkeypatch.setattr(render, "build_plotter", no_scene)
    assert render.show_layers(_layers(), static=False, **KWARGS) is None
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "STUDYUTILS_INTERACTIVE=1 jupyter lab" in out[0]
    monkeypatch.setenv(render.ENV_INTERACTIVE, "1")  # exported, but under papermill: still one line
    assert render.show_layers(_layers(), static=False, **KWARGS) is None
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "not started by JupyterLab" in out[0]


def test_on_shows_the_same_scene_through_the_trame_backend(monkeypatch, switch_on):
    import pyvista as pv

    calls = []

    def fake_show(self, *args, **kwargs):
        calls.append((self, args, kwargs))
        return "the widget"

    static = render.build_plotter(_layers(), **KWARGS)
    expected = (static.camera_position, len(static.actors))
    static.close()
    monkeypatch.setattr(pv.Plotter, "show", fake_show)
    assert render.show_layers(_layers(), **KWARGS) == "the widget"
    assert len(calls) == 1
    pl, args, kwargs = calls[0]
    assert kwargs.get("jupyter_backend") == "trame" and kwargs.get("return_viewer") is True and not args
    assert pl.notebook and pl.render_window is not None  # a notebook plotter, left open for the view
    assert (pl.camera_position, len(pl.actors)) == expected  # the static image's camera and layers
    assert tuple(pl.window_size) == SIZE
    pl.close()


REAL_SERVER = r"""
import asyncio, json, sys, urllib.request
import numpy as np
from studyutils.study import render

rng = np.random.default_rng(0)
p = rng.uniform(0, 50, (2000, 3)); p[:, 2] = 40 + 2 * np.sin(p[:, 0] / 5)
widget = render.show_layers([{"points": p}], window_size=(320, 240), title="real trame server")

def fetch():
    with urllib.request.urlopen(widget.src, timeout=20) as r:
        return r.status, r.read().decode("utf-8", "replace")

async def main():  # the server runs on this loop: fetch from a thread while it serves
    return await asyncio.to_thread(fetch)

status, page = asyncio.get_event_loop().run_until_complete(main())
pl = widget.viewer.plotter
print(json.dumps({"type": type(widget).__module__ + "." + type(widget).__name__, "src": widget.src,
                  "status": status, "page": page[:2000], "actors": len(pl.actors),
                  "size": list(pl.window_size), "iframe": widget.value}))
sys.stdout.flush()
"""


def test_a_real_trame_server_serves_the_view_headless(tmp_path):
    env = {**os.environ, render.ENV_INTERACTIVE: "1", "JPY_SESSION_NAME": str(tmp_path / "a.ipynb"),
           "PYVISTA_OFF_SCREEN": "true", "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow"}
    run = subprocess.run([sys.executable, "-c", REAL_SERVER], env=env, capture_output=True, text=True, timeout=180,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert got["type"] == "trame_pyvista.jupyter.Widget"
    assert got["src"].startswith("http://localhost:") and "ui=" in got["src"]
    assert got["status"] == 200 and "<html" in got["page"].lower()
    assert got["src"] in got["iframe"]  # the widget's iframe loads that page
    assert got["actors"] >= 2 and got["size"] == [320, 240]  # the cloud and the title, at the set size
