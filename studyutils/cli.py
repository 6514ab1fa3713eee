"""Command line: ``python -m studyutils <command>``.

Commands
--------
notebooks    run notebooks through papermill (``--quick`` for the CI budget)
data         check (and fetch) every file of the data registry
train        train a reconstruction model on a simulated dataset (resumable)
reconstruct  densify sonar frames with a checkpoint (npz, PLY/PCD, XTF, GSF, Kongsberg .all in;
             npz or PLY/PCD out; ``--samples S`` adds each point's depth variance over S runs)
map          the survey's terrain map (depth, its std, slope, roughness, hits) as a CF netCDF
             grid, optionally the dense cloud as PLY/PCD (studyutils.nav.mapfile)
validate     choose the guidance weight and solver steps of a checkpoint on the validation split
claims       summarise every checked paper claim from the figures' JSON

An error the user can cause (a missing or unreadable file, a wrong shape, NaN, a checkpoint of
the wrong kind, an output that cannot be written) is printed as one line, ``error: ...``, and the
command exits with status 2, leaving no partial output; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import sys

from studyutils.io.registry import DataError
from studyutils.study.config import UPSAMPLERS, VARIANTS


class UserError(Exception):
    """An error of the command's input or options: one line on stderr, exit status 2."""


# what a user can cause: bad or missing files, wrong shapes or values, unwritable outputs
USER_ERRORS = (UserError, ValueError, OSError, EOFError, DataError)


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if isinstance(err, (UserError, ValueError)) else f"{text} ({type(err).__name__})"


def _load_diffusion(path, device: str | None = None):
    """A diffusion-model checkpoint on ``device`` (default: the GPU when torch sees one); any other
    file is a ValueError."""
    from studyutils.recon.checkpoint import load_checkpoint

    return load_checkpoint(path, device=device)


def _shared_datasets(quick: bool) -> None:
    """Simulate the datasets the notebooks share whose cache file is missing, before parallel
    lanes start (a cached one is not read: the lanes read it themselves)."""
    from studyutils.sim import dataset as dsm
    from studyutils.sim import pings
    from studyutils.study.config import preset_for

    cfg = preset_for(quick)
    for fam in ("ur", "rm"):
        if not dsm.dataset_path(cfg, fam).is_file():
            dsm.build_dataset(cfg, fam, progress=False)
    if not dsm.dataset_path(cfg, "ur", "nav").is_file():
        dsm.build_nav_survey(cfg, "ur", progress=False)
    if not pings.pings_path(cfg, "ur").is_file():
        pings.survey_pings(cfg, "ur")
        pings._load_or_build.cache_clear()  # this process needs none of them


def _cmd_notebooks(args) -> int:
    from studyutils.study.notebooks import NotebooksFailed, run_all

    params = {"SEED": args.seed} if args.seed is not None else None
    try:
        timings = run_all(quick=args.quick, names=args.names, parameters=params, jobs=args.jobs,
                          prepare=lambda: _shared_datasets(args.quick))
    except NotebooksFailed as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    total = sum(t for _, t in timings)
    print(f"all {len(timings)} notebook(s) ran; their times add up to {total:.1f} s")
    return 0


def _cmd_data(args) -> int:
    from studyutils.io import registry

    failed = 0
    for name, item in registry.REGISTRY.items():
        try:
            path = registry.fetch(name)
            print(f"ok       {name:22s} {path}")
        except registry.DataError as err:
            failed += 1
            print(f"MISSING  {name:22s} {err}")
    if failed:
        print(f"error: {failed} data file(s) missing or corrupt (see above); set STUDYUTILS_DATA_MIRROR to a "
              f"local copy or let the command download them", file=sys.stderr)
    return 2 if failed else 0


def _cmd_train(args) -> int:
    from dataclasses import replace

    from studyutils.recon.checkpoint import with_variant
    from studyutils.recon.train import train, train_upsampler
    from studyutils.study.config import get_preset, override

    base = get_preset(args.preset, seed=args.seed)
    upsampler = args.variant in UPSAMPLERS
    cfg = base if upsampler else with_variant(base, args.variant)
    overrides = {k: v for k, v in (("max_minutes", args.minutes), ("max_steps", args.steps),
                                   ("validate_every_steps", args.validate_every), ("patience", args.patience))
                 if v is not None}
    if (args.validate_every is not None and args.validate_every < 0) or (args.patience is not None and args.patience < 1):
        raise UserError("--validate-every must be >= 0 (0: no validation) and --patience >= 1")
    if overrides:
        cfg = replace(cfg, train=replace(cfg.train, **overrides))
    if args.init and not (args.tag or args.name):
        raise UserError("--init fine-tunes another checkpoint: give the run a --tag or --name so it does not "
                        "overwrite the preset's checkpoint")
    if args.set and not (args.tag or args.name):
        raise UserError("--set changes the model: give the run a --tag or --name so it does not overwrite the "
                        "preset's checkpoint")
    if args.name and (upsampler or not args.name.replace("_", "").replace(".", "").isalnum()):
        raise UserError("--name applies to the diffusion variants and takes letters, digits, '.' and '_' only")
    cfg = override(cfg, args.set or [])
    print(f"training variant {args.variant} on {args.dataset} ({args.preset} preset, seed {args.seed}); "
          f"at most {cfg.train.max_minutes} min / {cfg.train.max_steps} steps"
          + (f", until the validation CD ({cfg.train.validate_frames} frames, every {cfg.train.validate_every_steps} "
             f"steps) has not improved {cfg.train.patience} times in a row" if cfg.train.validate_every_steps else "")
          + (f"; overrides {', '.join(args.set)} (tag {args.tag})" if args.set else ""))
    if upsampler:
        if args.set or args.init:
            raise UserError("--set and --init apply to the diffusion model's variants, not to "
                            f"{args.variant}")
        train_upsampler(cfg, args.dataset, args.variant, out_dir=args.out, resume=not args.no_resume,
                        export_dir=args.export_dir)
        return 0
    train(cfg, args.dataset, out_dir=args.out, resume=not args.no_resume, export_dir=args.export_dir,
          tag=args.tag or "", init=args.init, name=args.name)
    return 0


def _cmd_validate(args) -> int:
    import time

    from studyutils.recon import validation
    from studyutils.recon.checkpoint import checkpoint_meta, shipped_checkpoint, with_variant
    from studyutils.study.config import get_preset

    cfg = with_variant(get_preset(args.preset, seed=args.seed), args.variant)
    ckpt = shipped_checkpoint(args.dataset, args.variant, args.preset)
    if not ckpt.is_file():
        raise UserError(f"no checkpoint {ckpt}; train it first (`python -m studyutils train`)")
    start = time.perf_counter()
    sweep = validation.sampling_sweep(cfg, args.dataset, args.variant, args.guidance, args.steps,
                                      guidance_steps=args.guidance_steps, stride=args.stride, seed=args.seed,
                                      progress=True)
    chosen = validation.choose(sweep, args.tolerance)
    meta = {"preset": args.preset, "dataset": args.dataset, "variant": args.variant, "split": "val",
            "checkpoint_steps": checkpoint_meta(ckpt)["steps"], "sweep_s": round(time.perf_counter() - start, 1)}
    path = validation.write(ckpt, sweep, chosen, meta)
    for key, v in sweep["grid"].items():
        print(f"{key:18s} CD {v['cd_mean']:.4f} m  FS {v['fscore_mean']:.4f}")
    print(f"{validation.summary_line({**sweep, 'chosen': chosen})}; wrote {path}")
    return 0


def _cmd_claims(args) -> int:
    from pathlib import Path

    from studyutils.study import claims

    if args.figures is not None and not Path(args.figures).is_dir():
        raise UserError(f"figures folder {args.figures} does not exist (run `make figures` first)")
    rows = claims.write(args.figures)
    print(claims.markdown(rows))
    return 0


def _cmd_site(args) -> int:
    from studyutils.study import site

    try:
        pages = site.build(quiet=not args.verbose)
    except site.SiteError as err:
        raise UserError(str(err)) from None
    modes = {m: sum(p.mode == m for p in pages) for m in ("full", "quick", "source")}
    print(f"site: {len(pages)} notebook pages ({modes['full']} from the full run, {modes['quick']} from a quick run, "
          f"{modes['source']} without outputs) -> {site.SITE_DIR / 'index.html'}")
    return 0


def _at_least_one(args) -> None:
    """Refuse a count option (--points, --workers, --samples) below 1, before anything is read."""
    for flag, value in (("--points", args.points), ("--workers", args.workers), ("--samples", args.samples)):
        if value is not None and value < 1:
            raise UserError(f"{flag} must be at least 1, got {value}")


def _sampler(args) -> tuple[int | None, float | None, str]:
    """(steps, guidance, words) of ``--setting`` with ``--steps`` / ``--guidance`` on top."""
    from studyutils.study.config import SAMPLER_SETTINGS

    base = SAMPLER_SETTINGS[args.setting]
    steps = args.steps if args.steps is not None else base.get("steps")
    guidance = args.guidance if args.guidance is not None else base.get("guidance")
    return steps, guidance, f"sampler setting {args.setting}"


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
    return (f"trained {init.get('steps')} steps on {init.get('family', family)}, then fine-tuned {steps} steps "
            f"on {family}{kept}")


def _load_for(args):
    """(recon, cfg, payload, family) of ``--checkpoint`` on ``--device``."""
    recon, cfg, payload = _load_diffusion(args.checkpoint, _device(args))
    return recon, cfg, payload, payload["meta"].get("family", "ur")


def _cmd_reconstruct(args) -> int:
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
    steps, guidance, words = _sampler(args)
    n_out = args.points or recon.m
    print(f"checkpoint {args.checkpoint}: variant {cfg.model.variant}, {cfg.preset} preset, "
          f"{_trained(payload['meta'], family)}; every gated input point conditions its frame; "
          f"{n_out} points out per frame")
    print(f"reconstructing {survey.n_frames} frame(s) with {words}: {steps or cfg.model.sample_steps} solver steps, "
          f"guidance {cfg.model.guidance if guidance is None else guidance}, seed {args.seed}"
          + (f", {args.samples} runs per frame (variance)" if args.samples > 1 else "")
          + (f", {args.workers} worker processes" if args.workers > 1 else ""))
    start = time.perf_counter()

    def items():
        for src in survey.sources:
            yield from src.frames()

    res = reconstruct_stream(recon, items(), checkpoint=args.checkpoint, workers=args.workers,
                             total=survey.n_frames, seed=args.seed, steps=steps, guidance=guidance,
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


def _cmd_map(args) -> int:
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
    steps, guidance, words = _sampler(args)
    if not raw:
        print(f"checkpoint {args.checkpoint}: variant {cfg.model.variant}, {cfg.preset} preset, "
              f"{_trained(payload['meta'], family)}; {args.points or recon.m} points out per frame; "
              f"{words}: {steps or cfg.model.sample_steps} solver steps, guidance "
              f"{cfg.model.guidance if guidance is None else guidance}"
              + (f", {args.samples} runs per frame (variance)" if args.samples > 1 else ""))
    parts = Path(str(dest) + ".parts")
    if parts.is_dir():
        print(f"resuming: {len(list(parts.glob('frame*.npz')))} finished frame(s) in {parts}")
    start = time.perf_counter()
    try:
        smap = mapfile.survey_map(survey, recon, grid=grid, checkpoint=None if raw else args.checkpoint,
                                  seed=args.seed, steps=steps, guidance=guidance, points=args.points,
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


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser: every subcommand with its options (``main`` runs it; the
    README's commands are checked against it)."""
    parser = argparse.ArgumentParser(prog="python -m studyutils", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)
    nb = sub.add_parser("notebooks", help="run notebooks headless through papermill")
    nb.add_argument("names", nargs="*", help="notebook stems (default: all)")
    nb.add_argument("--quick", action="store_true", help="quick mode: CI budget, figures to build/figures")
    nb.add_argument("--seed", type=int, default=None, help="override the notebooks' SEED")
    nb.add_argument("--jobs", type=int, default=1,
                    help="lanes: notebooks run at once, one process and one thread each (default 1; "
                         "`make figures` uses 2)")
    nb.set_defaults(func=_cmd_notebooks)
    data = sub.add_parser("data", help="check and fetch the registry's data files")
    data.set_defaults(func=_cmd_data)
    tr = sub.add_parser("train", help="train a reconstruction model")
    tr.add_argument("--dataset", choices=("ur", "rm"), required=True)
    tr.add_argument("--variant", choices=VARIANTS + UPSAMPLERS,
                    required=True, help="a variant of the diffusion model, or the baseline gradpu / pointr")
    tr.add_argument("--preset", default="full", help="quick | full | paper")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--minutes", type=float, default=None, help="wall-time budget (default: the preset's)")
    tr.add_argument("--steps", type=int, default=None, help="step budget (default: the preset's)")
    tr.add_argument("--validate-every", type=int, default=None, metavar="STEPS",
                    help="validation CD every STEPS steps; the best weights are exported (default: the "
                         "preset's; 0: none)")
    tr.add_argument("--patience", type=int, default=None,
                    help="stop after this many validations in a row without improvement (default: the preset's)")
    tr.add_argument("--out", default=None, help="run folder (default build/train/<name>)")
    tr.add_argument("--export-dir", default=None, help="where the final checkpoint goes (default data/checkpoints)")
    tr.add_argument("--no-resume", action="store_true", help="start afresh even if the run folder has a checkpoint")
    tr.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                    help="override one config field, e.g. model.attention_depth=2 (repeatable; needs --tag)")
    tr.add_argument("--tag", default=None, help="suffix of the run and checkpoint name, e.g. depth2")
    tr.add_argument("--name", default=None, metavar="STEM",
                    help="the checkpoint's file stem instead of <dataset>_<variant>_<preset>[_<tag>], e.g. "
                         "ur_ours_paper_full (the random streams stay the default name's)")
    tr.add_argument("--init", default=None, metavar="CHECKPOINT",
                    help="start from this diffusion checkpoint's weights (fine-tuning, e.g. a model trained on "
                         "the other dataset; needs --tag)")
    tr.set_defaults(func=_cmd_train)
    cl = sub.add_parser("claims", help="summarise every checked paper claim from the figures' JSON (and the README)")
    cl.add_argument("--figures", default=None, help="figures folder (default: figures/ or STUDYUTILS_FIGURES_DIR)")
    cl.set_defaults(func=_cmd_claims)
    st = sub.add_parser("site", help="the study as static HTML (Sphinx + myst-nb) in build/site, from the executed "
                                     "notebooks (no re-execution, no network)")
    st.add_argument("--verbose", action="store_true", help="show Sphinx's output")
    st.set_defaults(func=_cmd_site)
    va = sub.add_parser("validate", help="choose guidance and solver steps on the validation split")
    va.add_argument("--dataset", choices=("ur", "rm"), required=True)
    va.add_argument("--variant", choices=VARIANTS, default="ours")
    va.add_argument("--preset", default="full", help="quick | full | paper")
    va.add_argument("--seed", type=int, default=0)
    va.add_argument("--guidance", type=float, nargs="+", default=[1.0, 2.0, 4.0, 6.0])
    va.add_argument("--guidance-steps", type=int, default=10, help="solver steps of the guidance stage")
    va.add_argument("--steps", type=int, nargs="+", default=[3, 5, 10, 20], help="the largest is the reference")
    va.add_argument("--stride", type=int, default=4, help="every k-th validation frame")
    va.add_argument("--tolerance", type=float, default=0.005,
                    help="fewest steps with CD within this share of the most steps' CD (the study default "
                         "0.005: within 0.5 %%; 0: the most accurate setting; tab4_runtime makes the 2 %% "
                         "runtime choice)")
    va.set_defaults(func=_cmd_validate)

    def survey_options(sp, what: str) -> None:
        sp.add_argument("--input", required=True, nargs="+",
                        help="sonar files (R2Sonic XTF, GSF, Kongsberg .all, recognised by content), folders of them, "
                             "datalists (a text file of paths, one per line), or npz frames / a PLY/PCD cloud")
        sp.add_argument("--checkpoint", default=None, required=what == "reconstruct",
                        help="a diffusion checkpoint" + ("" if what == "reconstruct" else
                                                         "; 'none' maps the soundings without reconstruction"))
        sp.add_argument("--setting", choices=("fast", "study"), default="fast",
                        help="sampler: fast (guidance 1, 3 solver steps; within 2 %% of the study setting's CD on "
                             "validation frames, tab4_runtime) or study (the checkpoint's guidance and steps)")
        sp.add_argument("--steps", type=int, default=None, help="solver steps (overrides --setting)")
        sp.add_argument("--guidance", type=float, default=None, help="guidance weight (overrides --setting)")
        sp.add_argument("--seed", type=int, default=0)
        sp.add_argument("--points", type=int, default=None,
                        help="output points per frame (default: the checkpoint preset's r x N)")
        sp.add_argument("--pings-per-frame", type=int, default=None,
                        help="sonar files: pings per frame (default: chosen from the survey so a frame covers the "
                             "training footprint; printed)")
        sp.add_argument("--scale", type=float, default=None,
                        help="sonar files: model units per metre (default: training footprint / swath width; printed)")
        sp.add_argument("--crs", default=None,
                        help="the grid's projected CRS, e.g. EPSG:32610 (default: the UTM zone of the first position; "
                             "for npz frames, the CRS their world coordinates are in)")
        sp.add_argument("--max-frames", type=int, default=None, help="the survey's first frames only")
        sp.add_argument("--samples", type=int, default=1,
                        help="reverse runs per frame (default 1); S > 1 gives every point its depth variance over the "
                             "S runs (m^2)")
        sp.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the network runs (default cpu)")

    rc = sub.add_parser("reconstruct", help="densify sonar frames with a checkpoint")
    survey_options(rc, "reconstruct")
    rc.add_argument("--output", required=True,
                    help="npz (points, frame, poses, time_s), PLY/PCD, or LAS/LAZ (georeferenced, z up); written "
                         "only when every frame is done")
    rc.add_argument("--workers", type=int, default=1,
                    help="processes for a long survey (one torch thread each; the output equals one worker's)")
    rc.set_defaults(func=_cmd_reconstruct)

    mp = sub.add_parser("map", help="the survey's georeferenced grid (netCDF, GeoTIFF, BAG) and mapped points")
    survey_options(mp, "map")
    mp.add_argument("--method", choices=("diffusion", "raw"), default="diffusion",
                    help="diffusion (densify every frame, the default) or raw (the soundings)")
    mp.add_argument("--output", required=True,
                    help="the grid: .nc (CF-1.8 netCDF), .tif (GeoTIFF) or .bag (BAG); finished frames are kept in "
                         "OUTPUT.parts until the end, so an interrupted run resumes")
    mp.add_argument("--format", choices=("netcdf", "geotiff", "bag"), default=None,
                    help="the grid's format (default: from the output's suffix, which must agree)")
    mp.add_argument("--cloud", default=None, help="also write the mapped points (.las / .laz with the CRS, or .ply, z up)")
    mp.add_argument("--resolution", type=float, default=None,
                    help="cell size, m (default: from the depth, 5 %% of it on a 1-2-5 scale, at least 0.5 m)")
    mp.add_argument("--margin", type=float, default=2.0, help="free border around the data, m (default 2)")
    mp.add_argument("--occupancy", choices=("none", "octomap"), default="none",
                    help="octomap adds the navigation map's occupancy layer")
    mp.add_argument("--workers", type=int, default=1,
                    help="files mapped in parallel on a Dask LocalCluster of N processes (one torch thread each)")
    mp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the files on an existing Dask cluster (tcp://host:port) instead")
    mp.set_defaults(func=_cmd_map)
    for sp in (nb, data, tr, cl, va, rc, mp):
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the Python traceback of an error")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return args.func(args)
    except USER_ERRORS as err:
        if args.debug:
            raise
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("interrupted: nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
