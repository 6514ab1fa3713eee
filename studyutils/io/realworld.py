"""Real multibeam swaths as reconstruction frames, and their noise statistics (paper Sec. VII-B(3)).

The paper feeds raw EM2040 frames of its real dataset to the model trained in simulation and
reports CD 0.8094 m against a ground truth stitched from the same survey. That dataset is not
reachable offline; the package substitutes the R2Sonic XTF file (923 pings x 256 beams,
about 10 m depth; docs/data.md, "Real multibeam files") and takes real noise and outlier
statistics from the NOAA EM302 GSF file. This module holds the geometry and statistics that
the real-data notebook needs (its ground truth is stitched by
:func:`studyutils.io.stitching.stitch_map`, the stitcher of the simulated datasets too):

* :func:`ping_groups`       consecutive ping windows [start, stop) spread over a survey.
* :class:`FramePlacement` / :func:`place_frame`  a sensor-like frame for one ping window
  (x forward along the mean heading, y starboard, z down, origin above the input's centroid),
  with an isotropic scale about that origin (slopes are kept).
* :func:`footprint_mask`    which map points lie in the footprint swept by a ping window.
* :class:`SwathFrame` / :func:`swath_frames`  the input, previous-frame and footprint
  soundings of each window, split into input pings and held-out pings.
* :func:`local_plane_residuals` / :func:`beam_angle_statistics`  depth noise as a robust
  std in % of depth and rejected-beam rates, per beam-angle bin (docs/data.md, "Sonar noise model").

Arrays are NED (x north, y east, z down), metres, unless a docstring says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from studyutils.study.checks import as_cloud

MAD_TO_STD = 1.482_602_218_505_602
"""std / median absolute deviation for a Gaussian."""
ANGLE_BINS_DEG = (0.0, 30.0, 40.0, 50.0, 60.0)
"""|beam angle| bin edges of the EX1811 reject statistics (docs/data.md, "Sonar noise model")."""


# ------------------------------------------------------------------------------------ stitching
# ------------------------------------------------------------------------------------ frames
def ping_groups(n_pings: int, pings_per_frame: int, n_frames: int, first: int = 0) -> np.ndarray:
    """``n_frames`` windows of ``pings_per_frame`` consecutive pings, evenly spread.

    The first window starts at ping ``first`` (leave room for a previous window before it), the
    last one ends at ``n_pings``. Returns (F, 2) int64 [start, stop).
    """
    if not 1 <= pings_per_frame <= n_pings - first:
        raise ValueError(f"a window of {pings_per_frame} pings does not fit in pings {first}..{n_pings}")
    if n_frames < 1:
        raise ValueError(f"need at least one frame, got {n_frames}")
    starts = np.round(np.linspace(first, n_pings - pings_per_frame, n_frames)).astype(np.int64)
    return np.column_stack([starts, starts + pings_per_frame])


def circular_mean(angles_rad) -> float:
    """Mean direction of angles (radians) in [0, 2 pi): wraps correctly across north."""
    a = np.asarray(angles_rad, dtype=np.float64)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        raise ValueError("no finite angle to average")
    return float(np.mod(np.arctan2(np.sin(a).mean(), np.cos(a).mean()), 2 * np.pi))


@dataclass(frozen=True)
class FramePlacement:
    """A sensor-like frame of a real ping window, scaled isotropically about its origin.

    ``to_frame(p) = scale * (p - origin_ned) @ R`` with ``R`` the rotation from the frame's axes
    (x forward = heading, y starboard, z down) to NED. The origin lies above the input's centroid,
    ``altitude_m / scale`` real metres above it, so that the scaled frame's centroid sits
    ``altitude_m`` below the origin, like a simulated frame ``altitude_m`` above the seabed.
    """

    origin_ned: np.ndarray
    """(3,) metres."""
    heading_rad: float
    """Clockwise from north (the frame's x axis)."""
    scale: float
    """Model units per real metre."""

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3): frame axes (columns) in NED."""
        c, s = np.cos(self.heading_rad), np.sin(self.heading_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_frame(self, ned) -> np.ndarray:
        """(M, 3) NED metres -> (M, 3) scaled sensor-like coordinates."""
        p = np.asarray(ned, dtype=np.float64)
        return self.scale * (p - self.origin_ned) @ self.rotation

    def to_ned(self, local) -> np.ndarray:
        """Inverse of :meth:`to_frame`."""
        p = np.asarray(local, dtype=np.float64)
        return p / self.scale @ self.rotation.T + self.origin_ned


def place_frame(input_ned, headings_rad, scale: float, altitude_m: float) -> FramePlacement:
    """The placement of one frame: heading = circular mean of its pings' headings, origin
    ``altitude_m / scale`` above the centroid of its input points (``input_ned`` (M, 3))."""
    p = as_cloud(input_ned, "input_ned")
    if not (scale > 0 and altitude_m > 0):
        raise ValueError(f"scale and altitude_m must be positive, got {scale}, {altitude_m}")
    origin = p.mean(axis=0) - np.array([0.0, 0.0, altitude_m / scale])
    return FramePlacement(origin, circular_mean(headings_rad), float(scale))


@dataclass(frozen=True)
class SwathFrame:
    """One frame cut from a real swath: a window of consecutive pings, split into input and
    held-out pings, with its placement (all soundings NED, metres)."""

    start: int
    stop: int
    """The window is pings [start, stop)."""
    placement: FramePlacement
    input_ned: np.ndarray
    """(M, 3) every valid sounding of the window's input pings (before any sub-sampling)."""
    previous_ned: np.ndarray
    """(M', 3) the same for the window ``shift`` pings earlier: X_{i-1} of the temporal model."""
    footprint_ned: np.ndarray
    """(K, 3) every valid sounding of the window, input and held-out pings: the swept area."""


def swath_frames(ned, valid, headings_rad, groups, input_pings, shift: int, scale: float,
                 altitude_m: float) -> list[SwathFrame]:
    """Cut frames from a georeferenced swath.

    Parameters
    ----------
    ned : (P, B, 3) georeferenced soundings (``Swath.georeference()``); valid : (P, B) bool.
    headings_rad : (P,) heading per ping (``Swath.attitude[:, 2]``).
    groups : (F, 2) int windows [start, stop) (:func:`ping_groups`), each with start >= shift.
    input_pings : (P,) bool, the pings that may feed the input (the others are held out).
    shift : pings between a frame's window and its previous frame's window (>= 1).
    scale, altitude_m : see :func:`place_frame`.
    """
    pts = np.asarray(ned, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool) & np.isfinite(pts).all(axis=2)
    use = np.asarray(input_pings, dtype=bool)
    heading = np.asarray(headings_rad, dtype=np.float64)
    n_p = pts.shape[0]
    if ok.shape != pts.shape[:2] or use.shape != (n_p,) or heading.shape != (n_p,):
        raise ValueError(f"need ned (P, B, 3), valid (P, B), headings (P,), input_pings (P,); got "
                         f"{pts.shape}, {ok.shape}, {heading.shape}, {use.shape}")
    if shift < 1:
        raise ValueError(f"shift must be at least one ping, got {shift}")
    rows = np.arange(n_p)

    def soundings(a, b, inputs_only):
        sel = (rows >= a) & (rows < b) & (use if inputs_only else True)
        return pts[ok & sel[:, None]]

    frames = []
    for a, b in np.asarray(groups, dtype=np.int64):
        if a - shift < 0 or b > n_p or b <= a:
            raise ValueError(f"window [{a}, {b}) with shift {shift} does not fit in {n_p} pings")
        inp = soundings(a, b, True)
        if len(inp) < 3:
            raise ValueError(f"window [{a}, {b}) has only {len(inp)} input soundings")
        frames.append(SwathFrame(int(a), int(b), place_frame(inp, heading[a:b], scale, altitude_m), inp,
                                 soundings(a - shift, b - shift, True), soundings(a, b, False)))
    return frames


def footprint_mask(map_points, footprint_points, radius_m: float) -> np.ndarray:
    """(K,) bool: map points horizontally within ``radius_m`` of a footprint sounding.

    ``footprint_points`` (M, 3) are the soundings of the ping window (all of them, input and
    held-out), so the footprint is the area the sonar swept during the window.
    """
    m, f = as_cloud(map_points, "map_points"), as_cloud(footprint_points, "footprint_points")
    if not radius_m > 0:
        raise ValueError(f"radius_m must be positive, got {radius_m}")
    lo, hi = f[:, :2].min(0) - radius_m, f[:, :2].max(0) + radius_m
    box = np.all((m[:, :2] >= lo) & (m[:, :2] <= hi), axis=1)
    out = np.zeros(len(m), dtype=bool)
    if box.any():
        d, _ = cKDTree(f[:, :2]).query(m[box, :2], distance_upper_bound=radius_m)
        out[np.flatnonzero(box)] = np.isfinite(d)
    return out


def mean_spacing(points) -> float:
    """Mean horizontal distance from each point to its nearest neighbour (metres)."""
    p = as_cloud(points)
    if len(p) < 2:
        raise ValueError("need at least two points for a spacing")
    d, _ = cKDTree(p[:, :2]).query(p[:, :2], k=2)
    return float(d[:, 1].mean())


# ------------------------------------------------------------------------------------ statistics
def local_plane_residuals(points, valid, half_window: tuple[int, int] = (1, 2), min_neighbours: int = 6) -> np.ndarray:
    """Standardised leave-one-out residual of each beam's depth against a local plane.

    For beam (p, b) a plane ``z = a + b dx + c dy`` is fitted by least squares to the valid beams
    of pings p +- ``half_window[0]`` and beams b +- ``half_window[1]`` (the beam itself left out),
    in horizontal coordinates relative to the beam. The residual ``z - z_hat`` is divided by
    ``sqrt(1 + [(X^T X)^-1]_00)``, so that under a locally planar seabed with iid depth noise of
    std sigma the returned values have std sigma exactly (the prediction error of the fit is
    taken out).

    Parameters
    ----------
    points : (P, B, 3) float, metres (NED, or any frame whose z is depth); NaN where invalid.
    valid : (P, B) bool

    Returns
    -------
    (P, B) float64, metres; NaN where the beam is invalid or has fewer than ``min_neighbours``
    valid neighbours (or a degenerate neighbourhood).
    """
    pts = np.asarray(points, dtype=np.float64)
    ok0 = np.asarray(valid, dtype=bool)
    if pts.ndim != 3 or pts.shape[2] != 3 or ok0.shape != pts.shape[:2]:
        raise ValueError(f"need points (P, B, 3) and valid (P, B), got {pts.shape}, {ok0.shape}")
    if min_neighbours < 3:
        raise ValueError("a plane needs at least 3 neighbours")
    ok0 = ok0 & np.isfinite(pts).all(axis=2)
    P, B = ok0.shape
    hp, hb = half_window
    pad = np.pad(np.where(ok0[..., None], pts, np.nan), ((hp, hp), (hb, hb), (0, 0)), constant_values=np.nan)
    offsets = [(i, j) for i in range(-hp, hp + 1) for j in range(-hb, hb + 1) if (i, j) != (0, 0)]
    nb = np.stack([pad[hp + i:hp + i + P, hb + j:hb + j + B] for i, j in offsets], axis=2)  # (P, B, K, 3)
    d = nb - pts[:, :, None, :]  # relative to the centre beam
    ok = np.isfinite(d).all(axis=-1) & ok0[..., None]  # (P, B, K)
    w = ok.astype(np.float64)
    d = np.where(ok[..., None], d, 0.0)
    X = np.stack([w, d[..., 0] * w, d[..., 1] * w], axis=-1)  # (P, B, K, 3)
    A = np.einsum("pbki,pbkj->pbij", X, X)  # (P, B, 3, 3)
    rhs = np.einsum("pbki,pbk->pbi", X, d[..., 2] * w)  # (P, B, 3)
    out = np.full((P, B), np.nan)
    enough = ok.sum(axis=-1) >= min_neighbours
    if enough.any():
        a = A[enough]
        cond = np.linalg.cond(a)
        good = np.isfinite(cond) & (cond < 1e12)
        idx = np.flatnonzero(enough)[good]
        inv = np.linalg.inv(a[good])  # (n, 3, 3)
        coef = np.einsum("nij,nj->ni", inv, rhs.reshape(-1, 3)[idx])
        # z_hat - z0 = coef[0] (the plane at the centre, relative depths): residual = -coef[0]
        out.reshape(-1)[idx] = -coef[:, 0] / np.sqrt(1.0 + inv[:, 0, 0])
    return out


def robust_std(values) -> float:
    """1.4826 x median absolute deviation of the finite values (NaN if none)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan")
    return float(MAD_TO_STD * np.median(np.abs(v - np.median(v))))


def beam_angle_statistics(residual, depth, angle_deg, slot, rejected, edges_deg=ANGLE_BINS_DEG,
                          gross_factor: float = 5.0) -> dict:
    """Noise and outlier statistics per |beam angle| bin.

    Parameters
    ----------
    residual : (...,) metres, from :func:`local_plane_residuals` (NaN where not computed).
    depth : (...,) metres below the sonar (the % reference).
    angle_deg : (...,) beam angle from vertical, degrees (the sign is ignored).
    slot : (...,) bool, beam slots that count (a sounding was attempted or returned).
    rejected : (...,) bool, slots flagged as rejected / outliers (a subset of ``slot``).
    edges_deg : increasing bin edges of |angle|; bin k is [edges[k], edges[k+1]).
    gross_factor : a residual beyond ``gross_factor`` robust std of its bin counts as gross.

    Returns
    -------
    dict of lists (one entry per bin): ``bins`` (labels), ``slots``, ``residuals`` (how many
    residuals went in), ``residual_std_pct`` (robust std of residual / depth, in % of depth),
    ``rejected_pct`` (rejected / slots, %), ``gross_pct`` (% of the residuals beyond
    ``gross_factor`` robust std: outliers the flags did not catch).
    """
    r = np.asarray(residual, dtype=np.float64)
    shape = r.shape
    z, ang = np.asarray(depth, np.float64), np.abs(np.asarray(angle_deg, np.float64))
    slot, rej = np.asarray(slot, bool), np.asarray(rejected, bool)
    if not (z.shape == ang.shape == slot.shape == rej.shape == shape):
        raise ValueError(f"all inputs need one shape, got {shape}, {z.shape}, {ang.shape}, {slot.shape}, {rej.shape}")
    if (rej & ~slot).any():
        raise ValueError("rejected beams must be a subset of the slots")
    edges = [float(e) for e in edges_deg]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"edges_deg must increase strictly, got {edges_deg}")
    rel = np.where(np.isfinite(r) & (z > 0), r / np.where(z > 0, z, 1.0), np.nan)
    out = {"bins": [], "slots": [], "residuals": [], "residual_std_pct": [], "rejected_pct": [], "gross_pct": []}
    for lo, hi in zip(edges[:-1], edges[1:]):
        inbin = np.isfinite(ang) & (ang >= lo) & (ang < hi)
        s = inbin & slot
        v = rel[inbin & slot & ~rej]
        v = v[np.isfinite(v)]
        sd = robust_std(v)
        out["bins"].append(f"{lo:g}-{hi:g}")
        out["slots"].append(int(s.sum()))
        out["residuals"].append(int(len(v)))
        out["residual_std_pct"].append(100.0 * sd)
        out["rejected_pct"].append(100.0 * float(rej[s].mean()) if s.any() else float("nan"))
        gross = np.abs(v - np.median(v)) > gross_factor * sd if len(v) else np.zeros(0, bool)
        out["gross_pct"].append(100.0 * float(gross.mean()) if len(v) else float("nan"))
    return out


def scatter_beams(values, beam_index, n_beams: int, fill=np.nan) -> np.ndarray:
    """Put per-return values (M, ...) back into their beam slots: (n_beams, ...), ``fill`` elsewhere.

    For simulated pings, whose returns carry the index of their beam in the fan.
    """
    v = np.asarray(values)
    idx = np.asarray(beam_index, dtype=np.int64)
    if idx.shape != v.shape[:1]:
        raise ValueError(f"beam_index must be ({len(v)},), got {idx.shape}")
    if len(idx) and (idx.min() < 0 or idx.max() >= n_beams or len(np.unique(idx)) != len(idx)):
        raise ValueError(f"beam indices must be unique and in [0, {n_beams})")
    out = np.full((n_beams,) + v.shape[1:], fill, dtype=np.result_type(v.dtype, np.asarray(fill).dtype))
    out[idx] = v
    return out
