"""The configuration of the probabilistic terrain map (paper Sec. V): its tile, the occupancy
layer's OctoMap parameters, the elevation layer's Kalman fusion and the plane fits' windows.

Read by the layers (:mod:`studyutils.nav.occupancy`, :mod:`studyutils.nav.elevation`) and by the
map that puts them together (:mod:`studyutils.nav.ptm`, which re-exports :class:`PTMConfig`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from studyutils.sim.sonar import SonarConfig


@dataclass(frozen=True)
class PTMConfig:
    """Geometry and parameters of the probabilistic terrain map (paper Sec. V; defaults cited)."""

    x0_m: float = 0.0
    """North of the tile's south-west corner (world NED, m)."""
    y0_m: float = 0.0
    """East of the tile's corner (m)."""
    size_m: float = 250.0
    """Side of the square tile (paper: 250 m x 250 m)."""
    resolution_m: float = 0.5
    """Cell size of the 2-D layers (paper: 0.5 m), giving 500 x 500 cells."""

    occupancy_backend: str = "octomap"
    """``"octomap"`` (the real OctoMap), ``"blocks"`` (the same log-odds voxels in a block grid,
    vectorised: the fast backend), ``"numpy"`` (dense band, needs ``occupancy_band_z_m``; the
    test oracle) or ``"none"`` (elevation layers only)."""
    occupancy_resolution_m: float = 0.5
    """Voxel size of the occupancy tree (paper: 0.5 m)."""
    prob_hit: float = 0.7
    """OctoMap default, l_hit = logit(0.7) = +0.847."""
    prob_miss: float = 0.4
    """OctoMap default, l_miss = logit(0.4) = -0.405."""
    clamp_min: float = 0.1192
    """OctoMap default lower clamp, logit = -2.0."""
    clamp_max: float = 0.971
    """OctoMap default upper clamp, logit = +3.51."""
    occupancy_threshold: float = 0.5
    """A voxel is occupied when its probability is >= this (OctoMap default)."""
    occupancy_max_range_m: float = -1.0
    """OctoMap's ``maxrange``: longer rays mark free space only up to it; negative = unlimited."""
    occupancy_free_depth_m: float | None = 5.0
    """L: each ray carves free space over its last L metres (along the ray) before the return
    only (:func:`studyutils.nav.occupancy.scan_rays`); ``None`` = full rays from the sensor
    (OctoMap's own ``insertPointCloud``). Deviation from OctoMap, for speed. 5 m: on six frames
    of the full preset, the voxels from 1 m below to 2 m above the seabed (the band the map
    reads) keep 99.86 % of the full rays' labels (0.14 % become unknown, 0.003 % change label),
    and a 20,000-point frame visits 0.31 million voxels instead of 4.1 million; 21 % of the
    voxels up to 5 m above the seabed become unknown (a ray at incidence theta reaches only
    L cos(theta) above the seabed within its last L m). ``bench.occupancy_agreement``."""
    occupancy_band_z_m: tuple[float, float] | None = None
    """(z_min, z_max) NED band of the numpy backend (it is dense: 500 x 500 x band / res)."""

    mahalanobis_threshold: float = 2.5
    """Gate on |z - h| / sqrt(gate variance) (Fankhauser default 2.5); ``inf`` disables it."""
    gate_variance: str = "innovation"
    """Variance in the gate: ``"innovation"`` = s2 + s2_p (the innovation's own variance; our
    default) or ``"cell"`` = s2 (Fankhauser's code). Deviation, on purpose: after a few pings a
    cell's s2 falls well below one sonar point's s2_p (about 8e-3 m^2), and the cell-only gate
    then rejects most good points of later pings; the innovation gate rejects ~1 % of them."""
    min_variance_m2: float = 1.0e-4
    """Lower variance clamp after each frame (1 cm std; Fankhauser's long-range demo value)."""
    max_variance_m2: float = 1.0e2
    """Upper clamp: a cell whose variance exceeds it becomes unobserved again. Fankhauser's
    default 9e-4 m^2 (3 cm std) would blank every sonar cell (one point's variance is ~8e-3 m^2
    at 50 m altitude); 1e2 m^2 (10 m std) drops only cells inflated by repeated conflicts."""
    multi_height_noise_m2: float = 1.0e-2
    """Added to a cell's variance by a gated point of a later scan (Fankhauser: 9e-6 at robot
    scale). 1e-2 m^2 is about one sonar point's variance: a persistent disagreement of d metres
    is accepted after about (d / 2.5)^2 / 1e-2 such points instead of never."""
    replace_alpha: float = 0.0
    """In-scan shallower gated point: h <- a h + (1 - a) z (Fankhauser ``increase_height_alpha``)."""

    slope_window_cells: int = 5
    """Plane-fit window for the slope layer (5 x 5 cells = 2.5 m; nav-anchors 6a)."""
    flatness_window_cells: int = 5
    """Plane-fit window for the flatness layer."""
    min_fit_cells: int = 6
    """Observed cells a window needs for a plane fit (>= 4, so that the residual has a dof)."""

    sonar: SonarConfig = field(default_factory=SonarConfig)
    """Noise model of the points' variance (range and pointing std, sim.sonar)."""
    variance_floor_m2: float = 2.5e-3
    """Added to every modelled point variance (5 cm std). Assumption: covers what the sonar
    model leaves out, odometry error and the height spread inside a 0.5 m cell (a 30 deg slope
    spreads heights by res tan(30 deg) / sqrt(12) = 8 cm)."""

    def __post_init__(self) -> None:
        if self.occupancy_band_z_m is not None:
            object.__setattr__(self, "occupancy_band_z_m", tuple(float(v) for v in self.occupancy_band_z_m))
        for name in ("size_m", "resolution_m", "occupancy_resolution_m", "min_variance_m2"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be positive and finite, got {getattr(self, name)}")
        n = self.size_m / self.resolution_m
        if abs(n - round(n)) > 1e-9 * n:
            raise ValueError(f"size_m / resolution_m must be an integer, got {n}")
        if not all(math.isfinite(getattr(self, k)) for k in ("x0_m", "y0_m")):
            raise ValueError("x0_m and y0_m must be finite")
        if self.occupancy_backend not in ("octomap", "blocks", "numpy", "none"):
            raise ValueError(f"occupancy_backend must be octomap, blocks, numpy or none, got {self.occupancy_backend!r}")
        L = self.occupancy_free_depth_m
        if L is not None and not (L > 0 and math.isfinite(L)):
            raise ValueError(f"occupancy_free_depth_m must be positive and finite or None, got {L}")
        for name in ("prob_hit", "prob_miss", "clamp_min", "clamp_max", "occupancy_threshold"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        if not (self.prob_miss < 0.5 < self.prob_hit and self.clamp_min < self.clamp_max):
            raise ValueError("need prob_miss < 0.5 < prob_hit and clamp_min < clamp_max")
        if self.gate_variance not in ("innovation", "cell"):
            raise ValueError(f"gate_variance must be 'innovation' or 'cell', got {self.gate_variance!r}")
        if not self.mahalanobis_threshold > 0:
            raise ValueError(f"mahalanobis_threshold must be > 0, got {self.mahalanobis_threshold}")
        if not self.min_variance_m2 < self.max_variance_m2:
            raise ValueError("need min_variance_m2 < max_variance_m2")
        if not (self.multi_height_noise_m2 >= 0 and self.variance_floor_m2 >= 0 and 0 <= self.replace_alpha <= 1):
            raise ValueError("need multi_height_noise_m2 >= 0, variance_floor_m2 >= 0, 0 <= replace_alpha <= 1")
        for name in ("slope_window_cells", "flatness_window_cells"):
            k = getattr(self, name)
            if not (isinstance(k, int) and k >= 3 and k % 2 == 1):
                raise ValueError(f"{name} must be an odd int >= 3, got {k}")
        if not 4 <= self.min_fit_cells <= min(self.slope_window_cells, self.flatness_window_cells) ** 2:
            raise ValueError(f"min_fit_cells must be in [4, window^2], got {self.min_fit_cells}")

    @classmethod
    def from_tile(cls, tile: tuple[float, float, float, float], **kwargs) -> PTMConfig:
        """Config for a square ``tile`` = (x0, x1, y0, y1) in metres (e.g. ``NavSurvey.tile``)."""
        x0, x1, y0, y1 = map(float, tile)
        if not math.isclose(x1 - x0, y1 - y0, rel_tol=1e-9) or x1 <= x0:
            raise ValueError(f"tile must be a non-empty square (x0, x1, y0, y1), got {tile}")
        return cls(x0_m=x0, y0_m=y0, size_m=x1 - x0, **kwargs)

    @property
    def n_cells(self) -> int:
        """Cells per side (500 at the defaults)."""
        return int(round(self.size_m / self.resolution_m))
