"""Off-screen 3-D rendering with pyvista: fixed camera, size, colour map and theme.

Renders go to an image array (``(H, W, 3)`` uint8) that :func:`studyutils.study.figures.save_image`
writes with its numbers. No window is ever opened: ``PYVISTA_OFF_SCREEN=true`` and
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` are set (if unset) before VTK loads, which
renders through EGL with Mesa's llvmpipe on a machine without a display (environment.md).

Coordinates: the package works in NED (x north, y east, z down). Renders want z up, so the
functions here take NED points and show them in ENU (x east, y north, z up) via :func:`ned_to_enu`.

Interactive views (JupyterLab only): :func:`build_plotter` builds the scene, which
:func:`render_layers` turns into the static image and :func:`show_layers` shows as an interactive
view through pyvista's trame backend (``jupyter_backend="trame"``), one code path for both. The
switch is explicit and off by default: views are interactive only when ``STUDYUTILS_INTERACTIVE=1``
*and* the kernel was started by a Jupyter server (``STUDYUTILS_INTERACTIVE=1 jupyter lab``).
JupyterLab's server gives each notebook kernel ``JPY_SESSION_NAME``; papermill starts its kernels
itself and never sets it, so papermill runs (``make figures``, ``make test``, CI) stay off-screen
and static even with the variable exported. Saved figures always come from :func:`render_layers`.
The view's iframe points at a trame server on ``localhost``; for JupyterLab on a remote machine set
``pyvista.global_theme.trame.server_proxy_enabled = True`` (jupyter-server-proxy is installed).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studyutils.study import paths
from studyutils.study.checks import as_cloud

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

WINDOW_SIZE = (900, 600)
CMAP = "viridis"
ENV_INTERACTIVE = "STUDYUTILS_INTERACTIVE"
"""Set to ``1`` (before ``jupyter lab``) to make :func:`show_layers` interactive in JupyterLab."""


@dataclass(frozen=True)
class Camera:
    """A camera fixed relative to the scene's bounds: same numbers, same view, every run."""

    azimuth_deg: float = -55.0
    """Rotation about the vertical axis, from looking north."""
    elevation_deg: float = 35.0
    """Angle above the horizontal."""
    zoom: float = 1.0
    z_exaggeration: float = 1.0
    """Vertical exaggeration of the scene (1 = true slopes)."""


TOP_DOWN = Camera(azimuth_deg=0.0, elevation_deg=90.0)


def ned_to_enu(points: np.ndarray) -> np.ndarray:
    """(N, 3) NED (north, east, down) -> (N, 3) ENU (east, north, up)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    return np.column_stack([p[:, 1], p[:, 0], -p[:, 2]])


def _plotter(window_size, notebook: bool = False):
    import pyvista as pv

    if notebook:  # a plotter for a notebook's interactive view (still off-screen: trame streams it)
        pl = pv.Plotter(off_screen=True, notebook=True, window_size=list(window_size))
    else:
        pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    pl.set_background("white")
    return pl


def _place_camera(pl, bounds, camera: Camera):
    xmin, xmax, ymin, ymax, zmin, zmax = bounds
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, (zmin + zmax) / 2])
    radius = 0.5 * float(np.linalg.norm([xmax - xmin, ymax - ymin, zmax - zmin])) or 1.0
    az, el = np.deg2rad(camera.azimuth_deg), np.deg2rad(camera.elevation_deg)
    direction = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
    distance = 3.3 * radius / camera.zoom
    up = (0.0, 1.0, 0.0) if camera.elevation_deg >= 89.9 else (0.0, 0.0, 1.0)
    pl.camera_position = [tuple(centre + distance * direction), tuple(centre), up]


def build_plotter(layers, camera: Camera = Camera(), window_size=WINDOW_SIZE, title: str | None = None,
                  scalar_bar: str | None = "height (m)", clim=None, cmap: str = CMAP,
                  extent: np.ndarray | None = None, notebook: bool = False):
    """The scene of several layers: a ``pyvista.Plotter`` with every layer added and the camera placed.

    The one code path behind :func:`render_layers` (static image) and :func:`show_layers`
    (interactive view). The caller renders or shows it, then closes it.

    Parameters
    ----------
    layers : list of dict
        Each ``{"points": (N, 3) NED}`` (a cloud, optional ``"scalars"`` (N,), ``"point_size"``,
        ``"color"``) or ``{"surface": (x (nx,), y (ny,), depth (ny, nx))}`` (a height-field in NED,
        NaN cells hidden), optional ``"opacity"``.
    camera, window_size, title, scalar_bar, clim, cmap
        Fixed view and style. ``clim`` defaults to the 1st-99th percentile of the scalars of the
        layers without a fixed ``color``.
    extent : (M, 3) NED points, optional
        Place the camera on the bounding box of these points instead of the layers' own bounds, so
        that several renders of one scene (e.g. one per method) share exactly one view.
    notebook : bool
        Build the plotter for a notebook's interactive view (``pv.Plotter(notebook=True)``).

    Returns
    -------
    pyvista.Plotter, not yet rendered.
    """
    import pyvista as pv

    if not layers:
        raise ValueError("nothing to render: no layers")
    pl = _plotter(window_size, notebook=notebook)
    actors = []
    for layer in layers:
        if "points" in layer:
            enu = ned_to_enu(as_cloud(layer["points"], "the cloud to render"))
            mesh = pv.PolyData(enu)
            scalars = layer.get("scalars", enu[:, 2])
        elif "surface" in layer:
            x, y, depth = layer["surface"]
            gx, gy = np.meshgrid(np.asarray(x, float), np.asarray(y, float))
            height = -np.asarray(depth, float)
            grid = pv.StructuredGrid(gy, gx, np.nan_to_num(height, nan=np.nanmin(height)))
            grid["valid"] = np.isfinite(height).ravel(order="F").astype(np.uint8)
            grid["height"] = np.nan_to_num(height, nan=np.nanmin(height)).ravel(order="F")
            mesh = grid.threshold(0.5, scalars="valid", all_scalars=True) if not np.isfinite(height).all() else grid
            scalars = mesh["height"]
        else:
            raise ValueError(f"a layer needs 'points' or 'surface', got keys {sorted(layer)}")
        actors.append((mesh, layer, np.asarray(scalars, float)))
    coloured = [s for _, layer, s in actors if "color" not in layer]
    if clim is None and coloured:  # robust: the 1st to 99th percentile, so outliers do not wash it out
        all_s = np.concatenate(coloured)
        clim = (float(np.nanpercentile(all_s, 1)), float(np.nanpercentile(all_s, 99)))
    clim = clim or (0.0, 1.0)
    for i, (mesh, layer, scalars) in enumerate(actors):
        mesh.scale([1.0, 1.0, camera.z_exaggeration], inplace=True)
        style = dict(opacity=layer.get("opacity", 1.0), show_scalar_bar=False)
        if "color" in layer:
            style["color"] = layer["color"]
        else:
            style.update(scalars=scalars, cmap=cmap, clim=clim)
        if "points" in layer:
            style.update(render_points_as_spheres=False, point_size=layer.get("point_size", 3.0), style="points")
        pl.add_mesh(mesh, **style)
    if scalar_bar and coloured:
        pl.add_scalar_bar(scalar_bar, color="black", vertical=True, position_x=0.86, position_y=0.15,
                        height=0.7, width=0.06, title_font_size=14, label_font_size=12)
        pl.update_scalar_bar_range(clim)
    if title:
        pl.add_text(title, font_size=11, color="black")
    bounds = pl.bounds
    if extent is not None:
        e = ned_to_enu(as_cloud(extent, "the extent"))
        lo, hi = e.min(0) * [1, 1, camera.z_exaggeration], e.max(0) * [1, 1, camera.z_exaggeration]
        bounds = (lo[0], hi[0], lo[1], hi[1], min(lo[2], hi[2]), max(lo[2], hi[2]))
    _place_camera(pl, bounds, camera)
    return pl


def render_layers(layers, camera: Camera = Camera(), window_size=WINDOW_SIZE, title: str | None = None,
                  scalar_bar: str | None = "height (m)", clim=None, cmap: str = CMAP,
                  extent: np.ndarray | None = None) -> np.ndarray:
    """Render several layers into one image (off-screen, the scene of :func:`build_plotter`).

    Parameters
    ----------
    layers, camera, window_size, title, scalar_bar, clim, cmap, extent
        As in :func:`build_plotter`.

    Returns
    -------
    (H, W, 3) uint8 image.
    """
    pl = build_plotter(layers, camera=camera, window_size=window_size, title=title, scalar_bar=scalar_bar,
                       clim=clim, cmap=cmap, extent=extent)
    try:
        image = pl.screenshot(return_img=True)
    finally:
        pl.close()
    return np.asarray(image)


def interactive_enabled() -> bool:
    """Whether :func:`show_layers` shows interactive views: ``STUDYUTILS_INTERACTIVE=1`` in a kernel
    that a Jupyter server started (``JPY_SESSION_NAME`` set; papermill never sets it)."""
    return os.environ.get(ENV_INTERACTIVE, "").strip() == "1" and bool(os.environ.get("JPY_SESSION_NAME"))


def export_scene(layers, name: str, **kwargs) -> Path:
    """Write the scene of :func:`build_plotter` as a standalone interactive page: vtk.js with the
    scene's data inlined (pyvista's trame export, no server and nothing from the network), to
    ``<scenes dir>/<name>.html`` (:func:`studyutils.study.paths.scenes_dir`); the study site
    embeds it in the notebook's page. Returns the path."""
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"a scene name is letters, digits, '_' and '-', got {name!r}")
    kwargs.pop("window_size", None)
    pl = build_plotter(layers, window_size=(800, 560), **kwargs)
    path = paths.scenes_dir() / f"{name}.html"
    try:
        with paths.atomic_path(path) as tmp:
            pl.trame.export_html(str(tmp))
    finally:
        pl.close()
    return path


def show_layers(layers, static: bool = True, scene: str | None = None, **kwargs):
    """The scene of :func:`render_layers` as an interactive view, when interactive views are on.

    Parameters
    ----------
    layers, **kwargs
        As in :func:`render_layers` (``camera``, ``window_size``, ``title``, ...).
    static : bool
        What to do when interactive views are off (:func:`interactive_enabled`): return the static
        image (``True``; the pixels of :func:`render_layers`), or render nothing and print one
        line that says how to turn them on (``False``; for a notebook cell whose static image is
        already saved).
    scene : str, optional
        Also write the scene as a standalone interactive page named ``scene``
        (:func:`export_scene`), whether or not interactive views are on.

    Returns
    -------
    The trame widget (display it: the last expression of a notebook cell) when on; else the
    (H, W, 3) uint8 image, or ``None`` with ``static=False``.
    """
    if scene:
        export_scene(layers, scene, **kwargs)
    if not interactive_enabled():
        if static:
            return render_layers(layers, **kwargs)
        if os.environ.get(ENV_INTERACTIVE, "").strip() == "1":
            print(f"interactive 3-D view off: {ENV_INTERACTIVE}=1, but this kernel was not started by "
                  "JupyterLab (papermill?): static only")
        else:
            print(f"interactive 3-D view off (to turn it on: {ENV_INTERACTIVE}=1 jupyter lab)")
        return None
    pl = build_plotter(layers, notebook=True, **kwargs)
    # pyvista's trame backend (trame-pyvista): a trame server in the kernel streams the view to an
    # iframe; the plotter stays open for it (pyvista never auto-closes a plotter shown in Jupyter)
    return pl.show(jupyter_backend="trame", return_viewer=True)


def render_points(points: np.ndarray, scalars: np.ndarray | None = None, **kwargs) -> np.ndarray:
    """Render one NED point cloud, coloured by height (or ``scalars``). See :func:`render_layers`."""
    layer = {"points": points}
    if scalars is not None:
        layer["scalars"] = scalars
    return render_layers([layer], **kwargs)


def render_surface(x: np.ndarray, y: np.ndarray, depth: np.ndarray, **kwargs) -> np.ndarray:
    """Render a height-field given as NED depth on a grid (x north (nx,), y east (ny,))."""
    return render_layers([{"surface": (x, y, depth)}], **kwargs)
