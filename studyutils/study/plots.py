"""Small matplotlib helpers shared by the notebooks (no I/O, no ``plt.show``)."""

from __future__ import annotations

import numpy as np


def hillshade(ax, heights: np.ndarray, resolution_m: tuple[float, float], cmap: str = "viridis",
              title: str | None = None, vert_exag: float = 1.0, colorbar: bool = True):
    """Draw a grid as colour-by-height blended with a hillshade (sun from the north-west).

    ``heights`` (ny, nx) in metres, positive up, row 0 south; NaN cells stay blank.
    Axes are in kilometres east and north of the grid's south-west corner.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource, Normalize

    h = np.asarray(heights, dtype=float)
    valid = np.isfinite(h)
    filled = np.where(valid, h, np.nanmean(h))
    dx, dy = resolution_m
    norm = Normalize(np.nanmin(h), np.nanmax(h))
    light = LightSource(azdeg=315, altdeg=45)
    rgb = light.shade(filled, cmap=plt.get_cmap(cmap), norm=norm, blend_mode="overlay",
                      vert_exag=vert_exag, dx=dx, dy=dy)
    rgba = np.dstack([rgb[..., :3], valid.astype(float)])
    ny, nx = h.shape
    ax.imshow(rgba, origin="lower", extent=(0, nx * dx / 1e3, 0, ny * dy / 1e3), interpolation="nearest")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    if title:
        ax.set_title(title)
    if colorbar:
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        ax.figure.colorbar(sm, ax=ax, label="height (m)", shrink=0.8)
    return ax


CHAR_IN = 0.075
"""Inches a character of a table cell takes at the tables' 9 pt (a generous mean, so text fits)."""


def table_figure(rows: list[list], header: list[str], title: str | None = None, col_width: float = 1.6):
    """A matplotlib figure holding a table (for tables saved as PNG beside their JSON).

    Each column is ``col_width`` inches wide (the first, the row labels, twice that), or wider
    where its longest cell or header needs it, so that no text is cut.
    """
    import matplotlib.pyplot as plt

    cells = [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in row] for row in rows]
    longest = [max([len(str(h))] + [len(r[j]) for r in cells]) for j, h in enumerate(header)]
    inches = [max((2.0 if j == 0 else 1.0) * col_width, CHAR_IN * c + 0.25) for j, c in enumerate(longest)]
    total = sum(inches)
    fig, ax = plt.subplots(figsize=(max(6.0, total + 0.4), 0.3 * (len(rows) + 1) + 0.4))
    ax.axis("off")
    table = ax.table(cellText=cells, colLabels=header, loc="center", cellLoc="center",
                     colWidths=[w / total for w in inches])
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    table.scale(1.0, 1.25)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig
