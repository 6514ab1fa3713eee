"""The survey commands: reconstruct and map a survey's frames from sonar or point-cloud files.

Heavy imports stay inside the commands, so that ``--help`` and a wrong option answer at once.
"""

from __future__ import annotations

import sys

from studyutils.cli.errors import UserError


def _load_diffusion(path, device: str | None = None):
    """A diffusion-model checkpoint on ``device`` (default: the GPU when torch sees one); any other
    file is a ValueError."""
    from studyutils.recon.checkpoint import load_checkpoint

    return load_checkpoint(path, device=device)


def _at_least_one(args) -> None:
    """Refuse a count option (--points, --workers, --samples) below 1, before anything is read."""
    for flag, value in (("--points", args.points), ("--workers", args.workers), ("--samples", args.samples)):
        if value is not None and value < 1:
            raise UserError(f"{flag} must be at least 1, got {value}")


def _sampler(args, recon, payload: dict | None = None):
    """(sampling, words): the checkpoint's setting (``recon.sampling``) with ``--setting``'s and
    ``--steps`` / ``--guidance`` on top; a distilled checkpoint (its payload's ``sampler``) runs at
    the sampler it was trained for. (None, "") for a raw map (no checkpoint)."""
    from studyutils.study.config import SAMPLER_SETTINGS

    if recon is None:
        return None, ""
    if (payload or {}).get("sampler"):
        setting, words = {}, "the distilled sampler"
        if args.steps is not None or args.guidance is not None:
            print("note: --steps / --guidance run the distilled checkpoint away from the sampler it was trained for")
    else:
        setting, words = SAMPLER_SETTINGS[args.setting], f"sampler setting {args.setting}"
    return recon.sampling.updated(**setting).updated(sample_steps=args.steps, guidance=args.guidance), words


def _device(args) -> str:
    import torch

    if args.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: torch sees no CUDA GPU on this machine (use --device cpu)")
    return args.device


def _open_survey(args, recon_cfg=None, family="ur"):
    from studyutils.nav import mapfile
    from studyutils.sim.dataset import training_frame
    from studyutils.study.config import get_preset

    train = training_frame(recon_cfg or get_preset("full"), family)
    survey = mapfile.open_survey(args.input, crs=args.crs, scale=args.scale, pings_per_frame=args.pings_per_frame,
                                 train=train, max_frames=args.max_frames)
    for src in survey.sources:
        print(f"input {src.path}: {src.describe}")
        for note in src.notes:
            print(f"note: {note}")
    if survey.crs is not None:
        print(f"grid CRS: {survey.crs.crs.name}" + (f" (EPSG:{survey.crs.epsg})" if survey.crs.epsg else ""))
    return survey


def _trained(meta: dict, family: str) -> str:
    """How a checkpoint was trained, in words: its steps, and for a fine-tuning those of its start."""
    steps, init = meta.get("step"), meta.get("init")
    if not init:
        return f"trained {steps} steps on {family}"
    kept = " (validation kept the starting weights)" if steps == 0 else ""
    if meta.get("distilled"):
        t = meta["distilled"]["teacher_sampler"]
        return (f"distilled in {steps} steps from {init.get('file')} at w = {t['guidance']:g}, "
                f"{t['sample_steps']} solver steps{kept}")
    return (f"trained {init.get('steps')} steps on {init.get('family', family)}, then fine-tuned {steps} steps "
            f"on {family}{kept}")


def _load_for(args):
    """(recon, cfg, payload, family) of ``--checkpoint`` on ``--device``."""
    recon, cfg, payload = _load_diffusion(args.checkpoint, _device(args))
    return recon, cfg, payload, payload["meta"].get("family", "ur")


def cmd_reconstruct(args) -> int:
    import time

    from studyutils.io import frames as fio
    from studyutils.recon.survey import reconstruct_stream

    _at_least_one(args)
    dest = fio.check_output(args.output, suffixes=fio.OUTPUT_SUFFIXES + (".las", ".laz"))
    recon, cfg, payload, family = _load_for(args)
    survey = _open_survey(args, cfg, family)
    if dest.suffix.lower() in (".las", ".laz") and survey.crs is None:
        raise UserError(f"output {dest}: LAS/LAZ needs a CRS; frames in local metres have none (give --crs, or write "
                        f"npz / PLY)")
    sampling, words = _sampler(args, recon, payload)
    n_out = args.points or recon.m
    print(f"checkpoint {args.checkpoint}: variant {cfg.model.variant}, {cfg.preset} preset, "
          f"{_trained(payload['meta'], family)}; every gated input point conditions its frame; "
          f"{n_out} points out per frame")
    print(f"reconstructing {survey.n_frames} frame(s) with {words}: {sampling.sample_steps} solver steps, "
          f"guidance {sampling.guidance}, seed {args.seed}"
          + (f", {args.samples} runs per frame (variance)" if args.samples > 1 else "")
          + (f", {args.workers} worker processes" if args.workers > 1 else ""))
    start = time.perf_counter()

    def items():
        for src in survey.sources:
            yield from src.frames()

    res = reconstruct_stream(recon, items(), checkpoint=args.checkpoint, workers=args.workers,
                             total=survey.n_frames, seed=args.seed, sampling=sampling,
                             points=n_out, samples=args.samples, progress=True)
    took = time.perf_counter() - start
    out, n_in = res.points, res.points_in
    sonar = survey.sonar
    if dest.suffix.lower() in (".las", ".laz"):
        import numpy as np

        from studyutils.io import rasters
        from studyutils.study import geometry

        n0, e0 = survey.origin_ne
        world = [geometry.to_world(o, p) for o, p in zip(out, res.poses)]
        cloud = np.concatenate(world)
        pts = np.column_stack([cloud[:, 1] + e0, cloud[:, 0] + n0, cloud[:, 2]])
        rasters.write_points(dest, pts, crs=survey.crs.crs,
                             variance=None if res.variances is None else np.concatenate(res.variances))
    else:
        fio.write_frames(dest, out, res.poses, res.times_s, to_world=sonar, variances=res.variances)
    rate = ""
    pings = sum(s.geometry.pings for s in survey.sources) if sonar and args.max_frames is None else 0
    if pings:
        rate = f", {pings / took:.1f} pings per second"
    print(f"wrote {sum(len(o) for o in out)} points in {len(out)} frame(s) to {dest} "
          f"({took / len(out):.2f} s per frame, {n_in / took:.0f} input points per second{rate})")
    return 0


def cmd_map(args) -> int:
    import shlex
    import time
    from datetime import datetime, timezone
    from pathlib import Path

    from studyutils.io import frames as fio
    from studyutils.nav import mapfile

    raw = args.method == "raw" or str(args.checkpoint).lower() == "none"
    if args.method == "diffusion" and args.checkpoint is None:
        raise UserError("map needs --checkpoint CKPT (or --checkpoint none / --method raw for the input points)")
    _at_least_one(args)
    if raw and args.samples > 1:
        raise UserError("--samples needs a diffusion checkpoint (a raw map has no reverse runs)")
    if args.resolution is not None and not (0 < args.resolution < float("inf")):
        raise UserError(f"--resolution must be a positive number of metres, got {args.resolution}")
    if not (0 <= args.margin < float("inf")):
        raise UserError(f"--margin must be a non-negative number of metres, got {args.margin}")
    suffixes = tuple(mapfile.FORMATS)
    dest = fio.check_output(args.output, suffixes=suffixes)
    fmt = mapfile.FORMATS[dest.suffix.lower()]
    if args.format is not None and args.format != fmt:
        raise UserError(f"--format {args.format} but the output {dest} is {fmt} by its suffix "
                        f"({', '.join(f'{k} {v}' for k, v in mapfile.FORMATS.items())})")
    cloud = fio.check_output(args.cloud, suffixes=(".las", ".laz", ".ply")) if args.cloud else None
    recon = cfg = None
    family = "ur"
    if raw and args.checkpoint is not None and str(args.checkpoint).lower() != "none":
        print(f"note: --method raw maps the input points; the checkpoint {args.checkpoint} is not used")
    if not raw:
        recon, cfg, payload, family = _load_for(args)
    survey = _open_survey(args, cfg, family)
    if fmt in ("geotiff", "bag") and survey.crs is None:
        raise UserError(f"output {dest}: {fmt} needs a CRS; frames in local metres have none (give --crs, or write .nc)")
    if cloud is not None and cloud.suffix.lower() in (".las", ".laz") and survey.crs is None:
        raise UserError(f"cloud {cloud}: LAS/LAZ needs a CRS; frames in local metres have none (give --crs, or .ply)")
    grid = mapfile.plan_grid(survey, args.resolution, args.margin)
    print(f"grid: {grid.nx} x {grid.ny} cells of {grid.resolution_m:g} m"
          + (" (from the depth)" if args.resolution is None else ""))
    sampling, words = _sampler(args, None if raw else recon, None if raw else payload)
    if not raw:
        print(f"checkpoint {args.checkpoint}: variant {cfg.model.variant}, {cfg.preset} preset, "
              f"{_trained(payload['meta'], family)}; {args.points or recon.m} points out per frame; "
              f"{words}: {sampling.sample_steps} solver steps, guidance {sampling.guidance}"
              + (f", {args.samples} runs per frame (variance)" if args.samples > 1 else ""))
    parts = Path(str(dest) + ".parts")
    if parts.is_dir():
        print(f"resuming: {len(list(parts.glob('frame*.npz')))} finished frame(s) in {parts}")
    start = time.perf_counter()
    try:
        smap = mapfile.survey_map(survey, recon, grid=grid, checkpoint=None if raw else args.checkpoint,
                                  seed=args.seed, sampling=sampling, points=args.points,
                                  samples=args.samples, occupancy=args.occupancy, parts=parts, workers=args.workers,
                                  scheduler=args.scheduler, keep_cloud=cloud is not None, progress=True)
    except KeyboardInterrupt:
        done = len(list(parts.glob("frame*.npz"))) if parts.is_dir() else 0
        print(f"interrupted: {done} of {survey.n_frames} frame(s) are kept in {parts}; run the same command again "
              f"to resume", file=sys.stderr)
        return 130
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    history = f"{stamp}: python -m studyutils {shlex.join(args.argv)}"
    mapfile.write_map(smap, dest, attrs={"history": history}, cloud=cloud)
    took = time.perf_counter() - start
    lay = smap.layers
    pings = sum(s.geometry.pings for s in survey.sources) if survey.sonar and args.max_frames is None else 0
    print(f"wrote {dest} ({fmt}): {smap.n_frames} frame(s), {smap.attrs['points']} points on {grid.nx} x {grid.ny} cells "
          f"of {grid.resolution_m:g} m; {int((lay.hits > 0).sum())} cells mapped ({int((lay.measured > 0).sum())} with "
          f"soundings, {int(((lay.reconstructed > 0) & (lay.measured == 0)).sum())} from the reconstruction alone); "
          f"{took:.1f} s" + (f", {pings / took:.1f} pings per second" if pings else "")
          + (f"; cloud {cloud}" if cloud else ""))
    return 0
