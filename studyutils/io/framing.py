"""Frames that look like training frames, chosen from the survey itself.

The model is trained on simulated frames of one geometry: one ping of a fan of
``across_aperture_deg`` x ``along_aperture_deg`` at the training altitude (URTerrain-like: 120 x
40 deg at 50 m, a footprint of about 173 m across by 36 m along), ``N`` returns in. A real survey
has its own altitude, swath width and ping spacing. Following the paper's real-data protocol
(Sec. VII-C: frames cut from the swath, the model used as trained), a real frame is brought to
the training geometry by two numbers (``fig05_realworld`` measures what they change):

- the **scale** ``s`` (model units per real metre) = training across-track footprint / the
  survey's swath width, so the across-track footprints match (an isotropic scale: slopes keep
  their angle);
- the **pings per frame** = the number of consecutive pings whose along-track length, times
  ``s``, equals the training along-track footprint.

:func:`survey_geometry` measures the survey, :func:`frame_settings` computes both numbers and
says, in ``notes``, where the data cannot be brought into the training range (a file shorter
than one frame, frames sparser than any training frame). Both are printed by ``reconstruct``
and ``map``; ``--scale`` and ``--pings-per-frame`` override them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SurveyGeometry:
    """What the frame rule needs of a swath (medians over pings; metres, seconds)."""

    altitude_m: float
    """Median depth of the accepted beams below the transducer."""
    swath_width_m: float
    """Median across-track extent of a ping's accepted beams."""
    ping_step_m: float
    """Median horizontal distance between the mean soundings of pings 10 apart, over 10."""
    ping_period_s: float
    """Median time between pings (NaN without ping times)."""
    returns_per_ping: float
    """Mean accepted beams per ping."""
    pings: int

    @property
    def ping_rate_hz(self) -> float:
        return 1.0 / self.ping_period_s if self.ping_period_s > 0 else float("nan")


def survey_geometry(swath, ned: np.ndarray, ok: np.ndarray) -> SurveyGeometry:
    """Measure a swath: ``swath`` a :class:`~studyutils.io.readers.Swath`, ``ned`` (P, B, 3) its
    georeferenced beams, ``ok`` (P, B) the beams that are used."""
    across = np.where(ok, swath.points[..., 1], np.nan)
    with np.errstate(invalid="ignore"):
        per_ping = ok.sum(axis=1)
        full = per_ping >= 2
        width = np.nanmax(across[full], axis=1) - np.nanmin(across[full], axis=1) if full.any() else np.zeros(0)
        centre = np.array([ned[p][ok[p]][:, :2].mean(axis=0) if per_ping[p] else (np.nan, np.nan)
                           for p in range(len(ok))])  # (P, 2)
    lag = max(1, min(10, len(centre) // 4))  # over 10 pings: a ping's mean sounding jitters along track
    steps = (np.linalg.norm(centre[lag:] - centre[:-lag], axis=1) / lag) if len(centre) > lag else np.zeros(0)
    steps = steps[np.isfinite(steps)]
    dt = np.diff(swath.time_s)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    return SurveyGeometry(
        altitude_m=float(np.median(swath.points[..., 2][ok])),
        swath_width_m=float(np.median(width)) if len(width) else float("nan"),
        ping_step_m=float(np.median(steps)) if len(steps) else float("nan"),
        ping_period_s=float(np.median(dt)) if len(dt) else float("nan"),
        returns_per_ping=float(per_ping.mean()),
        pings=int(len(ok)),
    )


@dataclass(frozen=True)
class TrainingFrame:
    """The footprint and input size of the frames a checkpoint was trained on."""

    across_m: float
    along_m: float
    altitude_m: float
    points_in: int
    min_points: int

    @classmethod
    def of(cls, cfg, family: str, sonar) -> TrainingFrame:
        """From a :class:`~studyutils.study.config.StudyConfig`, the training set's family (``ur`` /
        ``rm``) and the study sonar (a :class:`~studyutils.sim.sonar.SonarConfig`: its fan's
        apertures): the footprint of the fan over a flat seabed at the family's altitude.
        :func:`studyutils.sim.dataset.training_frame` passes the study's sonar."""
        if family not in ("ur", "rm"):
            raise ValueError(f"family must be 'ur' or 'rm', got {family!r}")
        alt = cfg.data.ur_altitude_m if family == "ur" else cfg.data.rm_altitude_m
        across = 2.0 * alt * math.tan(math.radians(sonar.across_aperture_deg / 2.0))
        along = 2.0 * alt * math.tan(math.radians(sonar.along_aperture_deg / 2.0))
        return cls(across, along, alt, cfg.data.points_per_frame, cfg.train.min_points_per_frame)


@dataclass(frozen=True)
class FrameSettings:
    """The frame rule's choice, and what the user should know of it."""

    scale: float
    pings_per_frame: int
    chosen: dict = field(default_factory=dict)
    """Which of the two numbers the rule computed (True) or the user named (False)."""
    notes: tuple = ()

    def describe(self, geom: SurveyGeometry) -> str:
        how = lambda k: "from the survey" if self.chosen.get(k) else "as given"  # noqa: E731
        return (f"scale {self.scale:.4g} ({how('scale')}: swath {geom.swath_width_m:.1f} m wide, altitude "
                f"{geom.altitude_m:.1f} m), {self.pings_per_frame} pings per frame ({how('pings_per_frame')}: "
                f"{self.pings_per_frame * geom.ping_step_m:.1f} m along track, about "
                f"{self.pings_per_frame * geom.returns_per_ping:.0f} returns)")


MIN_SCALE, MAX_SCALE = 1e-3, 1e3
"""Scales beyond these bring no survey to the training geometry: refused."""


def frame_settings(geom: SurveyGeometry, train: TrainingFrame, scale: float | None = None,
                   pings_per_frame: int | None = None) -> FrameSettings:
    """The scale and pings per frame that make a frame of ``geom`` look like a ``train`` frame.

    ``scale`` / ``pings_per_frame``: the user's values (None: computed). Raises ValueError when
    the survey cannot be measured (no ping with two accepted beams) or the scale would leave
    [:data:`MIN_SCALE`, :data:`MAX_SCALE`].
    """
    notes = []
    chosen = {"scale": scale is None, "pings_per_frame": pings_per_frame is None}
    if scale is None:
        if not (geom.swath_width_m > 0):
            raise ValueError("cannot measure the swath width (no ping holds two accepted beams): give --scale")
        scale = train.across_m / geom.swath_width_m
    if not (MIN_SCALE <= scale <= MAX_SCALE):
        raise ValueError(f"scale {scale:.3g} is outside [{MIN_SCALE:g}, {MAX_SCALE:g}]: a swath "
                         f"{geom.swath_width_m:.3g} m wide cannot be brought to the training footprint "
                         f"({train.across_m:.0f} m across)")
    if pings_per_frame is None:
        if geom.ping_step_m > 0:
            pings_per_frame = max(1, int(round(train.along_m / scale / geom.ping_step_m)))
        else:
            pings_per_frame = geom.pings
            notes.append("the pings do not move (no along-track step): one frame of every ping")
        if pings_per_frame > geom.pings:
            notes.append(f"a training-like frame needs {pings_per_frame} pings; the file holds {geom.pings}: one frame "
                         f"of {geom.pings} pings, {geom.pings * geom.ping_step_m * scale:.1f} m along track at the "
                         f"training scale against {train.along_m:.0f} m")
            pings_per_frame = geom.pings
    returns = pings_per_frame * geom.returns_per_ping
    if returns < train.min_points:
        notes.append(f"a frame holds about {returns:.0f} returns, fewer than any training frame "
                     f"({train.min_points}): the reconstruction is outside the training range")
    ratio = geom.altitude_m * scale / train.altitude_m
    if not 0.5 <= ratio <= 2.0:
        notes.append(f"at this scale the sonar sits {geom.altitude_m * scale:.0f} m above the seabed, the training "
                     f"altitude is {train.altitude_m:.0f} m (a narrower or wider fan than the study sonar's)")
    return FrameSettings(float(scale), int(pings_per_frame), chosen, tuple(notes))
