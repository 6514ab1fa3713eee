"""Simulated MBES datasets: survey, frames, ground truth, splits, cache (paper Sec. VII-A).

A dataset is one survey line flown by the AUV model (:mod:`studyutils.sim.auv`) at constant
altitude over a seeded terrain (:mod:`studyutils.sim.terrain`), pinged at 1 Hz by the MBES
simulator (:mod:`studyutils.sim.sonar`):

* ``ur`` -- URTerrain-like, 50 m above the seabed, 420 frames (paper);
* ``rm`` -- RMTerrain-like, 35 m above the seabed, 220 frames (paper).

Per frame i (all in frame i's sensor coordinates: x forward, y starboard, z down):

* ``points``   X_i: N returns drawn at random from the ping (noise, outliers, dropouts kept);
* ``gt``       G_i, the paper's way: every ping of the survey stitched with the odometry poses
  into a global map (outliers gated per column, voxel-averaged at ``map_voxel_m``), the part of the map inside frame i's
  aperture and range gate cropped, and r x N points drawn from it;
* ``gt_clean`` r x N points drawn uniformly over the same footprint on the true surface
  (diagnostics: what a perfect reconstruction would be);
* ``poses``    sensor-to-world 4 x 4 from the odometry; ``true_poses`` from the truth.

Splits are chronological, 70/20/10, with guard gaps: a frame whose footprint overlaps a
footprint of a later split is dropped from its own split, so no validation or test footprint
overlaps a training one (and no test footprint a validation one). The number dropped is stored.

Datasets are cached in ``<cache>/datasets/`` under a key made of the data config, the seed,
the terrain and sonar configs, :data:`DATASET_VERSION` and a hash of the simulation code
(:func:`code_version`); a change of any of them rebuilds.

A separate navigation survey (:func:`build_nav_survey`) flies lawn-mower lines over a held-out
250 m x 250 m tile of the same seabed for the terrain-map and planning notebooks.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass

import numpy as np

from studyutils.io.framing import TrainingFrame
from studyutils.io.stitching import stitch_map
from studyutils.sim import auv, sonar
from studyutils.sim.terrain import Surface, Terrain, terrain_config
from studyutils.study import geometry, paths, sources
from studyutils.study.config import DataConfig, StudyConfig, to_dict
from studyutils.study.seeding import stream

DATASET_VERSION = 1
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.7, 0.2, 0.1)
MESH_RESOLUTION_M = 0.5
FOOTPRINT_CELL_M = 2.0
"""Raster cell used to decide whether two footprints overlap."""


@dataclass(frozen=True)
class SurveyLayout:
    """Where a family's survey and navigation tile lie on its terrain (metres, NED)."""

    strip_x: tuple[float, float]
    strip_y: tuple[float, float]
    line_y: float
    line_x0: float
    nav_tile_x0: float
    nav_tile_y0: float
    nav_window_x: tuple[float, float]
    nav_window_y: tuple[float, float]


LAYOUTS = {
    # the strip holds the survey line and its swath (+-87 m at 50 m); the navigation window
    # holds the tile and the swath of its outer lines, and does not touch the strip's footprints
    "ur": SurveyLayout(strip_x=(0.0, 795.0), strip_y=(120.0, 380.0), line_y=250.0, line_x0=40.0,
                       nav_tile_x0=280.0, nav_tile_y0=480.0, nav_window_x=(180.0, 630.0),
                       nav_window_y=(400.0, 795.0)),
    "rm": SurveyLayout(strip_x=(0.0, 560.0), strip_y=(10.0, 200.0), line_y=105.0, line_x0=60.0,
                       nav_tile_x0=150.0, nav_tile_y0=270.0, nav_window_x=(90.0, 460.0),
                       nav_window_y=(225.0, 545.0)),
}


def family_params(data: DataConfig, family: str) -> tuple[int, float]:
    if family == "ur":
        return data.ur_frames, data.ur_altitude_m
    if family == "rm":
        return data.rm_frames, data.rm_altitude_m
    raise ValueError(f"unknown dataset family {family!r}; choose 'ur' or 'rm'")


def sonar_config(data: DataConfig) -> sonar.SonarConfig:
    """The MBES of the study at the preset's beam spacing."""
    return sonar.SonarConfig(resolution_deg=data.beam_resolution_deg)


def training_frame(cfg: StudyConfig, family: str = "ur") -> TrainingFrame:
    """The footprint and input size of ``family``'s training frames at ``cfg``'s preset (what
    the frame rule of :mod:`studyutils.io.framing` brings a real survey's frames to)."""
    return TrainingFrame.of(cfg, family, sonar_config(cfg.data))


@dataclass
class MBESDataset:
    """Frames of one survey with their ground truth (arrays in sensor coordinates, float32).

    points (F, N, 3), gt (F, rN, 3), gt_clean (F, rN, 3), poses / true_poses (F, 4, 4) float64,
    t (F,), split (F,) int8 (0 train, 1 val, 2 test, -1 dropped by a guard gap), n_returns (F,),
    n_map_points (F,) (map points inside each footprint before sampling), meta (dict).
    """

    points: np.ndarray
    gt: np.ndarray
    gt_clean: np.ndarray
    poses: np.ndarray
    true_poses: np.ndarray
    t: np.ndarray
    split: np.ndarray
    n_returns: np.ndarray
    n_map_points: np.ndarray
    meta: dict

    ARRAYS = ("points", "gt", "gt_clean", "poses", "true_poses", "t", "split", "n_returns", "n_map_points")

    def __len__(self) -> int:
        return len(self.points)

    def indices(self, split: str) -> np.ndarray:
        """Frame indices of ``split`` (``train``, ``val`` or ``test``), in time order."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
        return np.flatnonzero(self.split == SPLITS.index(split))

    def previous_in_frame(self, i: int) -> np.ndarray:
        """X_{i-1} expressed in frame i's sensor coordinates through the odometry (X_0 for i = 0)."""
        return self.past_in_frame(i, 1)

    def past_in_frame(self, i: int, k: int, points: np.ndarray | None = None) -> np.ndarray:
        """X_{i-k} (or ``points`` given in frame i-k's sensor coordinates) expressed in frame i's
        sensor coordinates through the odometry (frame 0 for i - k < 0): float32 for the dataset's
        own frame, float64 for ``points``."""
        j = max(i - k, 0)
        pts = self.points[j] if points is None else points
        out = geometry.to_world(np.asarray(pts, dtype=np.float64), geometry.relative(self.poses[i], self.poses[j]))
        return out.astype(np.float32) if points is None else out

    def to_world(self, i: int, which: str = "points") -> np.ndarray:
        """Frame i's ``points``, ``gt`` or ``gt_clean`` in world NED coordinates (odometry pose)."""
        return geometry.to_world(getattr(self, which)[i].astype(np.float64), self.poses[i])

    def save(self, path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, meta=np.array(json.dumps(self.meta)), **{k: getattr(self, k) for k in self.ARRAYS})
        tmp.replace(path)

    @classmethod
    def load(cls, path) -> "MBESDataset":
        with np.load(path) as f:
            missing = [k for k in (*cls.ARRAYS, "meta") if k not in f.files]
            if missing:
                raise ValueError(f"{path} is not a dataset of this version (missing {missing}); delete it")
            return cls(**{k: f[k] for k in cls.ARRAYS}, meta=json.loads(str(f["meta"])))


# ------------------------------------------------------------------------------------ geometry
def in_aperture(p_sensor: np.ndarray, cfg: sonar.SonarConfig) -> np.ndarray:
    """Which sensor-frame points (N, 3) lie inside the fan (both apertures) and the range gate:
    the frame's footprint (the ground truth is cropped to it)."""
    r = np.linalg.norm(p_sensor, axis=1)
    d = p_sensor / np.maximum(r, 1e-9)[:, None]
    across = np.degrees(np.arcsin(np.clip(d[:, 1], -1, 1)))
    along = np.degrees(np.arctan2(d[:, 0], d[:, 2])) - cfg.tilt_deg
    return ((np.abs(across) <= cfg.across_aperture_deg / 2) & (np.abs(along) <= cfg.along_aperture_deg / 2)
            & (r >= cfg.range_min_m) & (r <= cfg.range_max_m))


def _sample(rng: np.random.Generator, points: np.ndarray, n: int) -> np.ndarray:
    """n of the points at random: without replacement when there are enough, else with."""
    if len(points) == 0:
        raise ValueError("cannot sample from an empty frame")
    idx = rng.choice(len(points), size=n, replace=len(points) < n)
    return points[idx]


def _clean_footprint(surface: Surface, pose: np.ndarray, cfg: sonar.SonarConfig, n: int,
                     rng: np.random.Generator, hint_world: np.ndarray) -> np.ndarray:
    """n points uniform in area over the frame's footprint on the true surface (world NED)."""
    lo, hi = hint_world[:, :2].min(0) - 2.0, hint_world[:, :2].max(0) + 2.0
    x0, x1, y0, y1 = surface.extent
    lo, hi = np.maximum(lo, [x0, y0]), np.minimum(hi, [x1, y1])
    kept, total = [], 0
    for _ in range(50):
        xy = rng.uniform(lo, hi, size=(2 * n, 2))
        p = np.column_stack([xy, surface.depth_at(xy[:, 0], xy[:, 1])])
        p = p[in_aperture(geometry.to_sensor(p, pose), cfg)]
        kept.append(p)
        total += len(p)
        if total >= n:
            break
    p = np.concatenate(kept)
    if len(p) < n:
        raise ValueError("the frame's footprint on the true surface is too small to sample")
    return p[:n]


MAP_CELL_M = 1.0
MAP_GATE_M = 1.0


def _global_map(world_points: list[np.ndarray], voxel_m: float) -> np.ndarray:
    """Stitch frames into one map: :func:`studyutils.io.stitching.stitch_map` (a robust per-column
    gate of ``MAP_CELL_M`` columns and ``MAP_GATE_M``, then voxel averaging)."""
    return stitch_map(np.concatenate(world_points), voxel_m, MAP_CELL_M, MAP_GATE_M)


def footprint_cells(xy: np.ndarray) -> np.ndarray:
    """Sorted unique int64 keys of the FOOTPRINT_CELL_M cells the points (K, 2) fall in."""
    ij = np.floor(xy / FOOTPRINT_CELL_M).astype(np.int64) + (1 << 20)
    return np.unique(ij[:, 0] << 21 | ij[:, 1])


def _dilate(cells: np.ndarray) -> np.ndarray:
    """The cells and their 8 neighbours."""
    shifts = [(da << 21) + db for da in (-1, 0, 1) for db in (-1, 0, 1)]
    return np.unique(np.concatenate([cells + s for s in shifts]))


def guarded_split(n_frames: int, footprints: list[np.ndarray]) -> tuple[np.ndarray, dict]:
    """Chronological 70/20/10 split; frames overlapping a later split's footprint are dropped.

    Returns the split label per frame (0/1/2, -1 dropped) and the counts dropped per gap.
    """
    bounds = np.round(np.cumsum((0,) + SPLIT_FRACTIONS) * n_frames).astype(int)
    split = np.empty(n_frames, dtype=np.int8)
    for k in range(3):
        split[bounds[k]:bounds[k + 1]] = k
    dropped = {}
    for k in (0, 1):  # train vs later splits, then val vs test
        later = _dilate(np.unique(np.concatenate([footprints[i] for i in range(n_frames) if split[i] > k])))
        n = 0
        for i in range(bounds[k + 1] - 1, bounds[k] - 1, -1):
            if np.isin(footprints[i], later, assume_unique=True).any():
                split[i] = -1
                n += 1
        dropped[f"{SPLITS[k]}_dropped"] = n
    for k, name in enumerate(SPLITS):
        if not (split == k).any():
            raise ValueError(f"the guard gaps leave no {name} frame; the survey is too short for its footprint")
    return split, dropped


# ------------------------------------------------------------------------------------ building
def fly_and_ping(surface: Surface, waypoints: np.ndarray, altitude_m: float, n_frames: int | None,
                  data: DataConfig, seed: int, name: str, progress: bool):
    """Fly the waypoints, ping once per second, return the trajectory's sensor poses and pings."""
    from tqdm.auto import tqdm

    cfg = sonar_config(data)
    if not cfg.range_min_m < altitude_m < cfg.range_max_m:
        raise ValueError(f"{name}: altitude {altitude_m} m is outside the sonar's range gate "
                         f"{cfg.range_min_m}-{cfg.range_max_m} m: no return would be in the gate")
    vertices, triangles = surface.mesh()
    mbes = sonar.MBESSonar(cfg, vertices, triangles)
    traj = auv.fly_survey(waypoints, altitude_m, lambda x, y: surface.depth_at(x, y, clamp=True), sample_dt=1.0 / cfg.rate_hz,
                          ins_noise=auv.INSNoise() if data.ins_noise else None,
                          rng=stream(seed, f"{name}/ins"))
    if n_frames is not None:
        if len(traj.t) < n_frames:
            raise ValueError(f"{name}: the survey line gives {len(traj.t)} frames, fewer than {n_frames}")
        traj = auv.Trajectory(traj.t[:n_frames], traj.states[:n_frames], traj.odometry[:n_frames],
                              traj.controls[:n_frames])
    altitude = surface.depth_at(traj.states[:, 0], traj.states[:, 1]) - traj.states[:, 2]
    if altitude.min() <= cfg.range_min_m:
        raise ValueError(f"{name}: the AUV comes within {altitude.min():.1f} m of the seabed, inside the "
                         f"{cfg.range_min_m} m range gate; lower the terrain relief or raise the altitude")
    true_poses = sonar.sensor_pose(traj.poses("states"), cfg)
    odo_poses = sonar.sensor_pose(traj.poses("odometry"), cfg)
    rng = stream(seed, f"{name}/sonar")
    pings = [mbes.ping(p, rng) for p in tqdm(true_poses, desc=f"{name}: pings", disable=not progress)]
    empty = [i for i, p in enumerate(pings) if len(p) == 0]
    if empty:
        raise ValueError(f"{name}: frames {empty[:10]} have no return inside the range gate")
    return traj, cfg, true_poses, odo_poses, pings


def _frames_with_gt(surface, cfg, true_poses, odo_poses, pings, data: DataConfig, seed: int, name: str,
                    progress: bool):
    """Sub-sample the frames, stitch the map, crop and sample the ground truth of every frame."""
    from tqdm.auto import tqdm

    n, m = data.points_per_frame, data.points_out
    world = [geometry.to_world(p.points, odo) for p, odo in zip(pings, odo_poses)]
    gmap = _global_map(world, data.map_voxel_m)
    gmap = gmap[np.argsort(gmap[:, 0])]  # sorted by north: a frame's candidates are one slab
    rng_in, rng_gt, rng_clean = (stream(seed, f"{name}/{s}") for s in ("subsample", "gt", "gt_clean"))
    points, gt, gt_clean, n_map, footprints = [], [], [], [], []
    for i in tqdm(range(len(pings)), desc=f"{name}: ground truth", disable=not progress):
        odo, true = odo_poses[i], true_poses[i]
        points.append(_sample(rng_in, pings[i].points, n))
        lo, hi = world[i][:, :2].min(0) - 2.0, world[i][:, :2].max(0) + 2.0
        a, b = np.searchsorted(gmap[:, 0], [lo[0], hi[0]])
        cand = gmap[a:b]
        cand = cand[(cand[:, 1] >= lo[1]) & (cand[:, 1] <= hi[1])]
        local = geometry.to_sensor(cand, odo)
        local = local[in_aperture(local, cfg)]
        n_map.append(len(local))
        gt.append(_sample(rng_gt, local, m))
        clean_world = _clean_footprint(surface, true, cfg, m, rng_clean, geometry.to_world(pings[i].points, true))
        gt_clean.append(geometry.to_sensor(clean_world, true))
        footprints.append(footprint_cells(clean_world[:, :2]))
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    return f32(points), f32(gt), f32(gt_clean), np.array(n_map), footprints, gmap


def code_version() -> str:
    """Hash of the source of this module and of every study module it reaches through its imports
    (the simulator, the terrain, the seabed grids, the config): an edit to any of them rebuilds."""
    return sources.source_version(__name__)


def cache_key(cfg: StudyConfig, family: str, kind: str) -> str:
    parts = {
        "kind": kind, "family": family, "seed": cfg.seed, "data": to_dict(cfg.data),
        "terrain": asdict(terrain_config(family)), "sonar": asdict(sonar_config(cfg.data)),
        "layout": asdict(LAYOUTS[family]), "version": DATASET_VERSION, "code": code_version(),
    }
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def dataset_path(cfg: StudyConfig, family: str, kind: str = "survey"):
    return paths.cache_dir() / "datasets" / f"{kind}_{family}_{cache_key(cfg, family, kind)}.npz"


def build_dataset(cfg: StudyConfig, family: str, progress: bool = True, use_cache: bool = True) -> MBESDataset:
    """The survey dataset of ``family`` (``ur`` or ``rm``) for a config, from the cache if it is there."""
    n_frames, altitude = family_params(cfg.data, family)
    path = dataset_path(cfg, family)
    if use_cache and path.is_file():
        return MBESDataset.load(path)
    start = time.perf_counter()
    lay, name = LAYOUTS[family], f"{family}-survey"
    terrain = Terrain(family, cfg.seed)
    surface = terrain.surface(lay.strip_x, lay.strip_y, MESH_RESOLUTION_M)
    line_end = lay.strip_x[1] - 25.0
    waypoints = np.array([[lay.line_x0, lay.line_y], [line_end, lay.line_y]])
    traj, scfg, true_poses, odo_poses, pings = fly_and_ping(surface, waypoints, altitude, n_frames, cfg.data,
                                                             cfg.seed, name, progress)
    points, gt, gt_clean, n_map, footprints, _ = _frames_with_gt(surface, scfg, true_poses, odo_poses, pings,
                                                                 cfg.data, cfg.seed, name, progress)
    split, dropped = guarded_split(len(points), footprints)
    meta = {
        "family": family, "kind": "survey", "altitude_m": altitude, "seed": cfg.seed, "preset": cfg.preset,
        "key": cache_key(cfg, family, "survey"), "version": DATASET_VERSION, **dropped,
        "build_s": time.perf_counter() - start,
        "footprint_m2": [len(f) * FOOTPRINT_CELL_M**2 for f in footprints],
        "n_outliers": [int(p.outlier.sum()) for p in pings],
        "auv_altitude_m": (surface.depth_at(traj.states[:, 0], traj.states[:, 1]) - traj.states[:, 2]).tolist(),
    }
    ds = MBESDataset(points, gt, gt_clean, odo_poses, true_poses, traj.t, split,
                     np.array([len(p) for p in pings]), n_map, meta)
    ds.save(path)
    return ds


@dataclass
class NavSurvey:
    """The navigation survey: lawn-mower lines over a held-out tile, and the true seabed there.

    ``frames`` is an :class:`MBESDataset` (every frame labelled ``test``: none is trained on);
    ``surface`` the true seabed of the window (for collision checks); ``tile`` the
    (x0, x1, y0, y1) of the 250 m x 250 m tile in world NED metres.
    """

    frames: MBESDataset
    surface: Surface
    tile: tuple[float, float, float, float]


def nav_tile(cfg: StudyConfig, family: str = "ur") -> tuple[Surface, tuple]:
    """The true seabed around ``family``'s held-out navigation tile and the tile (x0, x1, y0, y1),
    without flying its survey."""
    lay, side = LAYOUTS[family], cfg.data.nav_tile_m
    tile = (lay.nav_tile_x0, lay.nav_tile_x0 + side, lay.nav_tile_y0, lay.nav_tile_y0 + side)
    return Terrain(family, cfg.seed).surface(lay.nav_window_x, lay.nav_window_y, MESH_RESOLUTION_M), tile


def build_nav_survey(cfg: StudyConfig, family: str = "ur", progress: bool = True,
                     use_cache: bool = True) -> NavSurvey:
    """Lawn-mower survey over the held-out navigation tile of ``family``'s seabed."""
    _, altitude = family_params(cfg.data, family)
    name, side = f"{family}-nav", cfg.data.nav_tile_m
    surface, tile = nav_tile(cfg, family)
    path = dataset_path(cfg, family, "nav")
    if use_cache and path.is_file():
        return NavSurvey(MBESDataset.load(path), surface, tile)
    start = time.perf_counter()
    swath = 2 * altitude * np.tan(np.radians(sonar_config(cfg.data).across_aperture_deg / 2))
    n_lines = max(2, int(np.ceil(side / (0.8 * swath))) + 1)
    ys = np.linspace(tile[2] + 0.1 * side, tile[3] - 0.1 * side, n_lines)
    waypoints = []
    for k, y in enumerate(ys):  # lawn-mower: alternate directions
        xs = (tile[0], tile[1]) if k % 2 == 0 else (tile[1], tile[0])
        waypoints += [(xs[0], y), (xs[1], y)]
    traj, scfg, true_poses, odo_poses, pings = fly_and_ping(surface, np.array(waypoints), altitude, None,
                                                             cfg.data, cfg.seed, name, progress)
    points, gt, gt_clean, n_map, footprints, _ = _frames_with_gt(surface, scfg, true_poses, odo_poses, pings,
                                                                 cfg.data, cfg.seed, name, progress)
    meta = {"family": family, "kind": "nav", "altitude_m": altitude, "seed": cfg.seed, "preset": cfg.preset,
            "tile": tile, "lines_y": ys.tolist(), "build_s": time.perf_counter() - start,
            "key": cache_key(cfg, family, "nav"), "version": DATASET_VERSION}
    ds = MBESDataset(points, gt, gt_clean, odo_poses, true_poses, traj.t, np.full(len(points), 2, np.int8),
                     np.array([len(p) for p in pings]), n_map, meta)
    ds.save(path)
    return NavSurvey(ds, surface, tile)


# ------------------------------------------------------------------------------ torch dataset
class FrameDataset:
    """Map-style torch dataset over one split: yields (X_{i-1} in frame i, X_i, G_i, pose_i).

    ``X_{i-1}`` is the previous frame of the survey (whatever its split: it is input, not truth)
    moved into frame i's coordinates with the odometry. Tensors are float32; pose float64.
    """

    def __init__(self, dataset: MBESDataset, split: str, clean_gt: bool = False):
        self.dataset, self.split = dataset, split
        self.index = dataset.indices(split)
        self.gt = dataset.gt_clean if clean_gt else dataset.gt

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int):
        import torch

        if not 0 <= k < len(self.index):
            raise IndexError(f"frame {k} out of range for the {len(self.index)} {self.split} frames")
        i = int(self.index[k])
        ds = self.dataset
        return (torch.from_numpy(ds.previous_in_frame(i)), torch.from_numpy(ds.points[i]),
                torch.from_numpy(self.gt[i]), torch.from_numpy(ds.poses[i]))


# ------------------------------------------------------------------------------ the seabed, the mapped frames
def survey_surface(cfg: StudyConfig, family: str) -> Surface:
    """The true seabed under a family's survey strip (what :func:`build_dataset` flew over)."""
    lay = LAYOUTS[family]
    return Terrain(family, cfg.seed).surface(lay.strip_x, lay.strip_y, MESH_RESOLUTION_M)


def mapping_frames(nav: NavSurvey, quick: bool) -> np.ndarray:
    """The navigation-survey frames the terrain-map notebooks reconstruct and fuse.

    Consecutive frames overlap by about 95 %, so every 8th frame (13 m apart against a 39 m
    along-track footprint, i.e. each cell seen about 3 times) keeps the map complete while the
    diffusion models reconstruct 8 times fewer frames on a CPU; quick mode takes every 4th.
    Every method's map is built from the same frames.
    """
    return np.arange(0, len(nav.frames), 4 if quick else 8)
