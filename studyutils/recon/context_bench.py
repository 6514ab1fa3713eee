"""The temporal-context benchmark: where past frames hold what the current one lacks.

At the paper's density every good method sits close to the floor of Table I, so temporal
context has no room to show there. This benchmark makes room, on the test frames of each
simulated survey:

* *sparse*: every frame (the current one and its past frames alike) thinned to ``SPARSE``
  returns, and the density sweep ``DENSITIES``;
* *holes*: the dataset's frames with beam sectors removed from the current frame only
  (:data:`studyutils.recon.context.HOLES`), scored on the whole frame and on the *hole region*
  (:func:`studyutils.recon.context.hole_mask`).

Each row is one method with a number of past frames (:class:`Row`): GP and single-frame LiDiff
(k = 0), the *oracle* (the same methods fed the union of the current and k past frames), the
paper's Ours (``ours_paper``: temporal attention on X_{i-1}), and the study's Ours, trained with
past frames in its condition (``past_frames`` > 0), with its controls (the past replaced by the current frame or
by frames from elsewhere, or left out). :func:`score_rows` returns per-frame CD (eq. 11),
FS-0.5, the hole-region CD and the vertical error against the true surface; the notebook
``temporal_context`` tabulates them with paired intervals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studyutils.recon import context, methods, metrics
from studyutils.study import geometry

SPARSE = 1000
"""Returns per frame of the sparse benchmark (a small AUV's sonar at low altitude)."""
DENSITIES = (1000, 2000, 4000)
PAST = (1, 2, 4)


@dataclass(frozen=True)
class Row:
    """One row of the benchmark: ``method`` of :mod:`studyutils.recon.methods` (checkpoint
    ``tag``), fed ``past`` context frames replaced by ``control``."""

    method: str
    past: int = 0
    control: str = "past"
    tag: str = ""

    @property
    def name(self) -> str:
        out = self.method + (f"_{self.tag}" if self.tag else "") + f"_k{self.past}"
        return out + (f"_{self.control}" if self.past and self.control != "past" else "")

    def label(self, labels: dict) -> str:
        base = labels.get(self.method + (f"_{self.tag}" if self.tag else ""), labels.get(self.method, self.method))
        if self.past == 0:
            return base
        what = {"past": "past", "current": "current frame as past", "elsewhere": "frames from elsewhere"}[self.control]
        return f"{base} + {self.past} {what}" if self.control == "past" else f"{base}, {what} (k = {self.past})"


def score_rows(rows, ds, cfg, family: str, indices, density=None, holes: str | None = None, seed: int = 0,
               surface=None, progress: bool = False, hole_m: float = context.HOLE_DISTANCE_M) -> dict:
    """Per-frame scores of every row on frames ``indices``: ``{row.name: {"cd_m": [...],
    "fscore": [...], "accuracy_m", "completeness_m", "hole_cd_m", "hole_completeness_m",
    "vertical_median_m"}}`` plus ``"hole_points"`` (ground-truth points in each frame's hole
    region, against the largest k of :data:`PAST` past frames, so every row is scored on the
    same region; ``hole_m`` its distance d, :func:`studyutils.recon.context.hole_mask`). ``surface``:
    the true seabed (:func:`studyutils.sim.dataset.survey_surface`) for the vertical error, or
    None to skip it."""
    indices = [int(i) for i in indices]
    masks = []
    for i in indices:
        cur, _ = methods.model_inputs(ds, i, cfg, density, seed, holes=holes)
        past = methods.context_frames(ds, i, cfg, max(PAST), density, seed)
        masks.append(context.hole_mask(ds.gt[i], cur, past, d_m=hole_m))
    out = {"hole_points": [int(m.sum()) for m in masks]}
    for row in rows:
        recs = methods.reconstruct_frames(row.method, ds, indices, cfg, train_family=family, seed=seed,
                                          tag=row.tag, density=density, past=row.past, control=row.control,
                                          holes=holes, progress=progress)
        per = {k: [] for k in ("cd_m", "fscore", "accuracy_m", "completeness_m", "hole_cd_m", "hole_completeness_m",
                               "vertical_median_m")}
        for rec, i, mask in zip(recs, indices, masks):
            m = metrics.evaluate(rec, ds.gt[i])
            h = context.region_scores(rec, ds.gt[i], mask)
            for k in ("cd_m", "fscore", "accuracy_m", "completeness_m"):
                per[k].append(float(m[k]))
            per["hole_cd_m"].append(float(h["cd_m"]))
            per["hole_completeness_m"].append(float(h["completeness_m"]))
            if surface is not None:
                pose = ds.true_poses[i]
                per["vertical_median_m"].append(
                    context.vertical_error(geometry.to_world(rec, pose), surface)["vertical_median_m"])
        out[row.name] = per
    return out


def context_rows(ks, controls: bool = True) -> list:
    """The context model with k past frames for each k of ``ks`` (k = 0: switched off) and, with
    ``controls``, the past replaced by the current frame and by frames from elsewhere."""
    rows = [Row("ours", k) for k in ks]
    if controls:
        rows += [Row("ours", max(ks), "current"), Row("ours", max(ks), "elsewhere")]
    return rows


def rows_for(bench: str, with_context: bool) -> list:
    """The rows of benchmark ``sparse``, ``sweep`` (the other densities) or ``holes``."""
    if bench == "sparse":
        return ([Row("gp", k) for k in (0,) + PAST] + [Row("lidiff", k) for k in (0,) + PAST] + [Row("ours_paper")]
                + (context_rows((0,) + PAST) if with_context else []))
    if bench == "sweep":
        return ([Row("gp"), Row("gp", 4), Row("lidiff"), Row("lidiff", 4), Row("ours_paper")]
                + (context_rows((0, 4), False) if with_context else []))
    if bench == "holes":
        return ([Row("gp"), Row("gp", 4), Row("lidiff"), Row("lidiff", 1), Row("lidiff", 4), Row("ours_paper")]
                + (context_rows((1, 4), False) if with_context else []))
    raise ValueError(f"unknown benchmark {bench!r}; choose sparse, sweep or holes")


def run_family(ds, cfg, family: str, indices, with_context: bool, seed: int = 0, surface=None,
               hole_m: float = context.HOLE_DISTANCE_M) -> dict:
    """Every benchmark of one survey: ``{"density_<n>": ..., "holes_<pattern>": ...}`` of
    :func:`score_rows`, n in N / 4, N / 2, N (N / 4 is the sparse benchmark, with the oracle's
    and the controls' rows) and every pattern of :data:`studyutils.recon.context.HOLES`
    (``hole_m``: the hole region's distance, which changes the scores, not the reconstructions)."""
    n = cfg.data.points_per_frame
    out = {}
    for d in (n // 4, n // 2, n):
        out[f"density_{d}"] = score_rows(rows_for("sparse" if d == n // 4 else "sweep", with_context), ds, cfg,
                                         family, indices, density=d, seed=seed, surface=surface, hole_m=hole_m)
    for h in context.HOLES:
        out[f"holes_{h}"] = score_rows(rows_for("holes", with_context), ds, cfg, family, indices, holes=h, seed=seed,
                                       surface=surface, hole_m=hole_m)
    return out


def test_frames(ds, family: str, quick: bool):
    """The benchmark's test frames: every third URTerrain-like, every second RMTerrain-like
    test frame (14 and 11 at the full preset); two of them in quick mode."""
    idx = ds.indices("test")[::3 if family == "ur" else 2]
    return idx[:2] if quick else idx


def mean(values) -> float:
    """Mean over frames, NaN (a frame without a hole region) left out."""
    v = np.asarray(values, dtype=float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
