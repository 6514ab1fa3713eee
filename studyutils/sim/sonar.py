"""3-D multibeam echosounder (MBES) simulator with a measured noise model (paper Sec. VII-A).

The paper's simulated sonar: 120 deg across-track x 40 deg along-track aperture, 0.5 deg beam
spacing, a 10-100 m range gate, 1 Hz, mounted at the front bottom of the AUV. Beams are cast
against a triangle mesh of the seabed with open3d's ``RaycastingScene``.

Frames (paper Sec. VII-A)
---------------------------
* World: NED, metres (x north, y east, z down; depth positive down).
* Sensor: x forward, y starboard, z down (Fossen's body axes), origin at the sonar head. A pose
  is the 4 x 4 sensor-to-world matrix. The sensor axes are parallel to the body axes; the
  mount (:func:`sensor_pose`) only shifts the origin.
* A beam with fan angles (across ``a``, along ``b``) points along
  ``d = R_y(b + tilt) R_x(a) e_z = (cos a sin(b + tilt), sin a, cos a cos(b + tilt))``:
  ``a`` is the steering angle out of the x-z plane (positive to starboard), ``b`` the angle in
  the x-z plane (positive forward). Over a flat seabed at depth ``h`` below an untilted sonar
  the range is ``h / (cos a cos b)`` and each along-angle row lands on a straight across-track
  line. ``tilt_deg`` turns the whole fan forward about the sensor y axis.

Noise model (measured on the real files of the data registry)
-------------------------------------------------------------
Per beam, with independent draws (all switched off by ``noise=False`` or ``rng=None``):

1. Range error along the beam, ``sigma_R(R) = sqrt(range_sigma_m^2 + (range_sigma_frac R)^2)``,
   and a pointing error ``sigma_theta`` of the across-track steering angle. On a surface with
   incidence ``phi`` this gives the total-propagated-uncertainty form of Hare et al. (1995) and
   Lurton (2003): ``sigma_z^2 = (cos phi sigma_R)^2 + (R sin phi sigma_theta)^2``. The defaults
   give a depth error of 0.15 % of depth at nadir rising to 0.19 % at 60 deg, matching the
   0.15-0.20 % measured on the EM302 (EX1811) file.
2. Outliers: a Bernoulli(p(|a|)) mask, piecewise constant in the across angle, with the rates
   of the EX1811 reject flags; an outlier's range is the true range times U(0.5, 1.2).
3. Dropouts: a Bernoulli mask with a probability that grows with |a| (outer beams) plus a
   grazing term that grows with the incidence angle past ``dropout_incidence_start_deg``
   (steep slopes). On a flat seabed the defaults empty 15 % of the beams, inside the
   13-16 % of empty beam slots of DotsonEast.
4. Optional navigation jitter: a rigid per-ping error of the *reported* pose (the rays are cast
   from the true pose), off by default.

The gate is applied to the measured range, so outliers can leave or enter it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from studyutils.study import geometry

_INVALID_ID = np.iinfo(np.uint32).max  # open3d's primitive id for a miss


@dataclass(frozen=True)
class SonarConfig:
    """Geometry and noise of the simulated MBES. Defaults: the paper's sonar (Sec. VII-A)."""

    across_aperture_deg: float = 120.0
    """Across-track (horizontal) aperture (paper: 120 deg)."""
    along_aperture_deg: float = 40.0
    """Along-track (vertical) aperture (paper: 40 deg)."""
    resolution_deg: float = 0.5
    """Beam spacing in both directions (paper: 0.5 deg; 241 x 81 = 19,521 beams)."""
    range_min_m: float = 10.0
    """Near end of the range gate (paper: 10 m)."""
    range_max_m: float = 100.0
    """Far end of the range gate (paper: 100 m)."""
    rate_hz: float = 1.0
    """Ping rate (paper: 1 Hz); used by the dataset module to time pings."""
    tilt_deg: float = 0.0
    """Forward tilt of the boresight about the sensor y axis (our choice; paper: down)."""
    mount_xyz_m: tuple[float, float, float] = (0.6, 0.0, 0.1)
    """Sonar head in the body frame (x fwd, y stbd, z down). Assumption: the paper says only
    "front bottom"; 0.6 m forward and 0.1 m down suit a REMUS-100-sized hull."""

    noise: bool = True
    """Master switch: False gives exact, noise-free pings whatever the generator."""
    range_sigma_m: float = 0.01
    """Constant part of the range std. Assumption, of the order of the R2Sonic's 0.9 cm at
    10 m (docs/data.md, "Real multibeam files")."""
    range_sigma_frac: float = 0.0015
    """Range std per metre of range: 0.15 % of range = 0.15 % of depth on a flat seabed, the low
    end of the EM302 residual of 0.15-0.20 % of depth (the real files of the data registry)."""
    angle_sigma_deg: float = 0.04
    """Across-track pointing std (8 % of the 0.5 deg beam; assumption). With the range term it
    gives sigma_z = 0.155 % of depth at 30 deg and 0.19 % at 60 deg (EM302: 0.15-0.20 %)."""
    outlier_edges_deg: tuple[float, ...] = (30.0, 40.0, 50.0)
    """Bin edges in |across angle| of the outlier table (the EX1811 bins of the data registry)."""
    outlier_prob: tuple[float, ...] = (0.012, 0.039, 0.043, 0.065)
    """Outlier probability per bin: EX1811 reject flags 1.0-1.4 % below 30 deg, 3.9 % at
    30-40, 4.3 % at 40-50, 6.5 % at 50-60 deg (the real files of the data registry); the last bin extends outward."""
    outlier_scale: tuple[float, float] = (0.5, 1.2)
    """An outlier's range is the true range times U(lo, hi) (the real files of the data registry)."""
    dropout_edges_deg: tuple[float, ...] = (30.0, 45.0, 55.0)
    """Bin edges in |across angle| of the dropout table (assumption)."""
    dropout_prob: tuple[float, ...] = (0.05, 0.15, 0.30, 0.45)
    """Dropout probability per bin. Assumption, shaped after DotsonEast's 13-16 % of empty beam
    slots "concentrated at the outer beams" (docs/data.md, "Real multibeam files"): 15 % over a flat seabed."""
    dropout_incidence_start_deg: float = 65.0
    """Incidence above which the grazing dropout term starts (assumption: above the 62 deg that
    a flat seabed reaches under an untilted sonar, so it acts on slopes only)."""
    dropout_grazing_prob: float = 0.5
    """Extra dropout probability at 90 deg incidence, linear from the start angle (assumption:
    "steep slopes", DotsonEast, docs/data.md, "Real multibeam files")."""
    nav_sigma_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Per-ping std of the reported position (off by default; Ling et al.'s per-point benchmark
    jitter is 0.5 / 0.5 / 0.2 m, docs/data.md, "Real multibeam files")."""
    nav_sigma_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Per-ping std of the reported roll, pitch, yaw (off by default)."""

    def __post_init__(self) -> None:
        for name in ("mount_xyz_m", "outlier_edges_deg", "outlier_prob", "outlier_scale",
                     "dropout_edges_deg", "dropout_prob", "nav_sigma_xyz_m", "nav_sigma_rpy_deg"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if not 0.0 < self.across_aperture_deg <= 180.0:
            raise ValueError(f"across_aperture_deg must be in (0, 180], got {self.across_aperture_deg}")
        if not 0.0 < self.along_aperture_deg < 180.0:
            raise ValueError(f"along_aperture_deg must be in (0, 180), got {self.along_aperture_deg}")
        if not self.resolution_deg > 0.0:
            raise ValueError(f"resolution_deg must be positive, got {self.resolution_deg}")
        if not (0.0 <= self.range_min_m < self.range_max_m and math.isfinite(self.range_max_m)):
            raise ValueError(
                f"need 0 <= range_min_m < range_max_m < inf, got {self.range_min_m}, {self.range_max_m}")
        if not self.rate_hz > 0.0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if not -90.0 <= self.tilt_deg <= 90.0:
            raise ValueError(f"tilt_deg must be in [-90, 90], got {self.tilt_deg}")
        for name in ("mount_xyz_m", "nav_sigma_xyz_m", "nav_sigma_rpy_deg"):
            vals = getattr(self, name)
            if len(vals) != 3 or not all(map(math.isfinite, vals)):
                raise ValueError(f"{name} must be 3 finite numbers, got {vals}")
        for name in ("range_sigma_m", "range_sigma_frac", "angle_sigma_deg",
                     "nav_sigma_xyz_m", "nav_sigma_rpy_deg"):
            vals = np.atleast_1d(getattr(self, name))
            if not (np.all(np.isfinite(vals)) and np.all(vals >= 0.0)):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        for kind in ("outlier", "dropout"):
            edges, prob = getattr(self, f"{kind}_edges_deg"), getattr(self, f"{kind}_prob")
            if len(prob) != len(edges) + 1:
                raise ValueError(f"{kind}_prob needs len({kind}_edges_deg) + 1 = {len(edges) + 1} "
                                 f"values, got {len(prob)}")
            if any(b <= a for a, b in zip(edges, edges[1:])):
                raise ValueError(f"{kind}_edges_deg must increase strictly, got {edges}")
            if not all(0.0 <= p <= 1.0 for p in prob):
                raise ValueError(f"{kind}_prob must lie in [0, 1], got {prob}")
        scale = self.outlier_scale
        if len(scale) != 2 or not 0.0 < scale[0] < scale[1] < math.inf:
            raise ValueError(f"outlier_scale must be (lo, hi) with 0 < lo < hi, got {self.outlier_scale}")
        if not 0.0 <= self.dropout_incidence_start_deg < 90.0:
            raise ValueError(
                f"dropout_incidence_start_deg must be in [0, 90), got {self.dropout_incidence_start_deg}")
        if not 0.0 <= self.dropout_grazing_prob <= 1.0:
            raise ValueError(f"dropout_grazing_prob must lie in [0, 1], got {self.dropout_grazing_prob}")

    @property
    def n_across(self) -> int:
        """Beams across-track (241 at the defaults)."""
        return int(math.floor(self.across_aperture_deg / self.resolution_deg + 1e-9)) + 1

    @property
    def n_along(self) -> int:
        """Beams along-track (81 at the defaults)."""
        return int(math.floor(self.along_aperture_deg / self.resolution_deg + 1e-9)) + 1


@dataclass(frozen=True, eq=False)
class SonarPing:
    """One ping's returns, M of them (M = 0 when nothing is in the gate: not an error).

    Attributes
    ----------
    points : (M, 3) float64, metres, in the sensor frame (measured, noisy when noise is on).
    ranges : (M,) float64, metres, measured slant range (= ``|points|``).
    across_deg, along_deg : (M,) float64, nominal fan angles of the beam (the sensor-frame
        along angle is ``along_deg + tilt_deg``).
    incidence_deg : (M,) float64, true angle between the beam and the seabed normal.
    outlier : (M,) bool, which returns were corrupted as outliers (diagnostics only).
    beam_index : (M,) int64, ``i_along * n_across + i_across`` into :func:`beam_directions`.
    pose : (4, 4) float64, the sensor-to-world pose to register the points with (the navigation
        estimate: the true pose plus the optional jitter).
    true_pose : (4, 4) float64, the pose the rays were cast from.
    """

    points: np.ndarray
    ranges: np.ndarray
    across_deg: np.ndarray
    along_deg: np.ndarray
    incidence_deg: np.ndarray
    outlier: np.ndarray
    beam_index: np.ndarray
    pose: np.ndarray
    true_pose: np.ndarray = field(repr=False)

    def __len__(self) -> int:
        return int(self.ranges.shape[0])


def beam_directions(config: SonarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit beam directions of the fan, in the sensor frame, tilt included.

    Returns
    -------
    dirs : (B, 3) float64, ``(cos a sin(b + tilt), sin a, cos a cos(b + tilt))``.
    across_deg, along_deg : (B,) float64, the fan angles ``a`` and ``b``, spaced by
        ``resolution_deg`` and centred on 0 (B = n_along x n_across, across varying fastest).
    """
    res = config.resolution_deg
    a = (np.arange(config.n_across) - (config.n_across - 1) / 2.0) * res  # (Na,)
    b = (np.arange(config.n_along) - (config.n_along - 1) / 2.0) * res  # (Nb,)
    along_deg, across_deg = (g.ravel() for g in np.meshgrid(b, a, indexing="ij"))  # (B,) each
    return _fan(across_deg, along_deg, config.tilt_deg), across_deg, along_deg


def _fan(across_deg: np.ndarray, along_deg: np.ndarray, tilt_deg: float) -> np.ndarray:
    """``R_y(along + tilt) R_x(across) e_z`` for each beam: (B, 3)."""
    a = np.radians(across_deg)
    b = np.radians(np.asarray(along_deg) + tilt_deg)
    return np.stack([np.cos(a) * np.sin(b), np.sin(a), np.cos(a) * np.cos(b)], axis=-1)


def sensor_pose(body_pose: np.ndarray, config: SonarConfig | None = None) -> np.ndarray:
    """Sensor-to-world pose(s) from body-to-world pose(s): ``body_pose @ T_body_sensor``.

    ``T_body_sensor`` translates by ``config.mount_xyz_m`` (body frame) with axes kept.

    Parameters
    ----------
    body_pose : (..., 4, 4) body-to-world (NED) homogeneous matrices.

    Returns
    -------
    (..., 4, 4) float64 sensor-to-world matrices.
    """
    config = config or SonarConfig()
    body_pose = np.asarray(body_pose, dtype=np.float64)
    if body_pose.shape[-2:] != (4, 4):
        raise ValueError(f"body_pose must have shape (..., 4, 4), got {body_pose.shape}")
    mount = np.eye(4)
    mount[:3, 3] = config.mount_xyz_m
    return body_pose @ mount


def outlier_probability(config: SonarConfig, across_deg: np.ndarray) -> np.ndarray:
    """Outlier probability per beam, from the table over |across angle|: same shape."""
    idx = np.searchsorted(config.outlier_edges_deg, np.abs(across_deg), side="right")
    return np.asarray(config.outlier_prob)[idx]


def dropout_probability(config: SonarConfig, across_deg: np.ndarray,
                        incidence_deg: np.ndarray) -> np.ndarray:
    """Dropout probability per beam: table over |across| + linear grazing term, clipped to 1."""
    idx = np.searchsorted(config.dropout_edges_deg, np.abs(across_deg), side="right")
    start = config.dropout_incidence_start_deg
    grazing = np.clip((np.asarray(incidence_deg) - start) / (90.0 - start), 0.0, 1.0)
    return np.minimum(np.asarray(config.dropout_prob)[idx] + config.dropout_grazing_prob * grazing, 1.0)


def range_sigma(config: SonarConfig, range_m: np.ndarray) -> np.ndarray:
    """Std of the range error along the beam, metres: ``sqrt(s0^2 + (k R)^2)``."""
    return np.hypot(config.range_sigma_m, config.range_sigma_frac * np.asarray(range_m))


def check_pose(pose: np.ndarray, name: str = "pose") -> np.ndarray:
    """``pose`` as float64 (..., 4, 4), or ValueError if it is not a finite rigid transform."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.ndim < 2 or pose.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must be a 4 x 4 homogeneous matrix, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(pose[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1]")
    rot = pose[..., :3, :3]
    if not (np.allclose(np.swapaxes(rot, -1, -2) @ rot, np.eye(3), atol=1e-6)
            and np.all(np.linalg.det(rot) > 0.0)):
        raise ValueError(f"{name}: the 3 x 3 block is not a rotation (orthonormal, det +1)")
    return pose


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Fossen's zyx rotation ``R_z(yaw) R_y(pitch) R_x(roll)``, (3, 3)."""
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


class MBESSonar:
    """Ray-cast MBES over a seabed mesh; builds the open3d scene once.

    Parameters
    ----------
    config : SonarConfig
    vertices : (V, 3) world NED coordinates, metres. They are shifted to their mean before the
        float32 scene is built, and every hit is re-intersected with its triangle in float64,
        so large (e.g. UTM) coordinates keep millimetre accuracy.
    triangles : (F, 3) integer vertex indices.
    """

    def __init__(self, config: SonarConfig, vertices: np.ndarray, triangles: np.ndarray) -> None:
        import open3d as o3d  # heavy import, deferred

        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or triangles.ndim != 2 or triangles.shape[1] != 3:
            raise ValueError(
                f"need vertices (V, 3) and triangles (F, 3), got {vertices.shape}, {triangles.shape}")
        if len(vertices) == 0 or len(triangles) == 0:
            raise ValueError("the seabed mesh is empty (no vertices or no triangles)")
        if not np.all(np.isfinite(vertices)):
            raise ValueError("the seabed mesh has NaN or inf vertices")
        if (not np.issubdtype(triangles.dtype, np.integer)
                or triangles.min() < 0 or triangles.max() >= len(vertices)):
            raise ValueError(f"triangles must be integer indices in [0, {len(vertices)})")
        self.config = config
        self.dirs, self.across_deg, self.along_deg = beam_directions(config)  # (B, 3), (B,), (B,)
        self._shift = vertices.mean(axis=0)  # (3,)
        local = vertices - self._shift  # (V, 3)
        v0, v1, v2 = (local[triangles[:, k]] for k in range(3))  # (F, 3) each
        normal = np.cross(v1 - v0, v2 - v0)  # (F, 3)
        norm = np.linalg.norm(normal, axis=1, keepdims=True)
        self._v0, self._normal = v0, normal / np.where(norm > 0.0, norm, 1.0)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(local.astype(np.float32), triangles.astype(np.uint32))

    @property
    def n_beams(self) -> int:
        """B, the beams per ping."""
        return len(self.dirs)

    def ping(self, pose: np.ndarray, rng: np.random.Generator | None = None) -> SonarPing:
        """One ping from sensor-to-world ``pose`` (4, 4); noise-free when ``rng`` is None."""
        pose = check_pose(pose)
        if pose.ndim != 2:
            raise ValueError(f"ping takes one (4, 4) pose, got {pose.shape}; use ping_batch")
        return self.ping_batch(pose[None], rng)[0]

    def ping_batch(self, poses: np.ndarray, rng: np.random.Generator | None = None) -> list[SonarPing]:
        """Pings from poses (F, 4, 4) with one ray cast (F x B rays).

        The result equals F calls of :meth:`ping` with the same generator (each ping draws a
        fixed number of variates in pose order). Batching saves little: the cast is about a
        quarter of a ping's time, the rest is per-beam numpy.
        """
        poses = check_pose(poses, "poses")
        if poses.ndim != 3:
            raise ValueError(f"poses must have shape (F, 4, 4), got {poses.shape}")
        n_f, n_b = len(poses), self.n_beams
        if n_f == 0:
            return []
        rot, org = poses[:, :3, :3], poses[:, :3, 3] - self._shift  # (F, 3, 3), (F, 3)
        world_dirs = self.dirs @ np.swapaxes(rot, 1, 2)  # (F, B, 3)
        rays = np.concatenate([np.broadcast_to(org[:, None], (n_f, n_b, 3)), world_dirs], axis=-1)
        hit = self._scene.cast_rays(rays.reshape(-1, 6).astype(np.float32))
        t32 = hit["t_hit"].numpy().reshape(n_f, n_b).astype(np.float64)  # (F, B)
        prim = hit["primitive_ids"].numpy().reshape(n_f, n_b)  # (F, B)
        return [self._make_ping(poses[f], org[f], world_dirs[f], t32[f], prim[f], rng)
                for f in range(n_f)]

    def _make_ping(self, pose, org, world_dirs, t32, prim, rng) -> SonarPing:
        cfg = self.config
        valid = np.isfinite(t32) & (prim != _INVALID_ID)  # (B,)
        ids = np.where(valid, prim, 0).astype(np.int64)
        n = self._normal[ids]  # (B, 3)
        cos_n = (n * world_dirs).sum(axis=1)  # (B,)
        # Re-intersect the hit triangle's plane in float64 (open3d works in float32).
        with np.errstate(divide="ignore", invalid="ignore"):
            t64 = (n * (self._v0[ids] - org)).sum(axis=1) / cos_n
        ok = valid & np.isfinite(t64) & (np.abs(cos_n) > 1e-6) & (np.abs(t64 - t32) < 1e-3 * (1 + t32))
        r_true = np.where(ok, t64, t32)  # (B,)
        incidence = np.degrees(np.arccos(np.clip(np.abs(cos_n), 0.0, 1.0)))  # (B,)

        r_meas, dirs = r_true.copy(), self.dirs
        outlier = np.zeros(len(r_true), dtype=bool)
        drop = np.zeros(len(r_true), dtype=bool)
        nav_pose = pose
        if cfg.noise and rng is not None:
            # Fixed draw counts per ping, so the stream does not depend on which beams hit.
            # Range error along the beam and across-track pointing error: together the TPU form
            # sigma_z^2 = (cos phi sigma_R)^2 + (R sin phi sigma_theta)^2 (module docstring).
            b = len(r_true)
            z_r, z_a = rng.standard_normal(b), rng.standard_normal(b)
            u_out, s_out, u_drop = rng.random(b), rng.uniform(*cfg.outlier_scale, b), rng.random(b)
            r_meas = np.where(valid, r_true, 0.0) + range_sigma(cfg, np.where(valid, r_true, 0.0)) * z_r
            dirs = _fan(self.across_deg + cfg.angle_sigma_deg * z_a, self.along_deg, cfg.tilt_deg)
            outlier = valid & (u_out < outlier_probability(cfg, self.across_deg))
            r_meas = np.where(outlier, r_true * s_out, r_meas)
            dirs = np.where(outlier[:, None], self.dirs, dirs)  # outliers stay on the nominal beam
            drop = u_drop < dropout_probability(cfg, self.across_deg, incidence)
            if any(cfg.nav_sigma_xyz_m) or any(cfg.nav_sigma_rpy_deg):
                err = np.eye(4)
                err[:3, :3] = _rpy_matrix(*np.radians(cfg.nav_sigma_rpy_deg) * rng.standard_normal(3))
                err[:3, 3] = np.asarray(cfg.nav_sigma_xyz_m) * rng.standard_normal(3)
                nav_pose = pose @ err
        keep = valid & ~drop & (r_meas >= cfg.range_min_m) & (r_meas <= cfg.range_max_m)  # (B,)
        idx = np.flatnonzero(keep)  # (M,)
        return SonarPing(
            points=r_meas[idx, None] * dirs[idx],
            ranges=r_meas[idx],
            across_deg=self.across_deg[idx],
            along_deg=self.along_deg[idx],
            incidence_deg=incidence[idx],
            outlier=outlier[idx],
            beam_index=idx.astype(np.int64),
            pose=nav_pose.copy(),
            true_pose=pose.copy(),
        )


def to_world(ping: SonarPing, true_pose: bool = False) -> np.ndarray:
    """The ping's points in world NED, (M, 3): registered with ``ping.pose`` (the navigation
    estimate) or, with ``true_pose=True``, with the pose the rays were cast from."""
    return geometry.to_world(ping.points, ping.true_pose if true_pose else ping.pose)
