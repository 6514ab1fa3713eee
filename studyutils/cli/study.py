"""The study's commands: notebooks, data, train, distill, validate, claims, site (``python -m studyutils``).

Heavy imports stay inside the commands, so that ``--help`` and a wrong option answer at once.
"""

from __future__ import annotations

import sys

from studyutils.cli.errors import UserError
from studyutils.study.config import UPSAMPLERS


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


def cmd_notebooks(args) -> int:
    """Run notebooks; a full run of every notebook (``make figures``) also writes its record,
    ``figures/make_figures.json`` (wall time, each notebook's time, commit, machine)."""
    import time

    from studyutils.study.notebooks import NotebooksFailed, cached_files, run_all, write_run_record

    params = {"SEED": args.seed} if args.seed is not None else None
    whole = not args.quick and not args.names and params is None
    cached, start = (cached_files() if whole else 0), time.perf_counter()
    try:
        timings = run_all(quick=args.quick, names=args.names, parameters=params, jobs=args.jobs,
                          prepare=lambda: _shared_datasets(args.quick))
    except NotebooksFailed as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - start
    total = sum(t for _, t in timings)
    print(f"all {len(timings)} notebook(s) ran in {wall:.1f} s; their times add up to {total:.1f} s")
    if whole:
        print(f"run record: {write_run_record(timings, wall, args.jobs, cached)}")
    return 0


def cmd_data(args) -> int:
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


def cmd_train(args) -> int:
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


def cmd_distill(args) -> int:
    from studyutils.recon.checkpoint import shipped_checkpoint
    from studyutils.recon.distill import distil
    from studyutils.study.config import get_preset

    get_preset(args.preset)  # an unknown preset: one line
    if args.variant == "pudm":
        raise UserError("pudm samples from pure noise: only the local diffusion's variants have a one-step sampler")
    if args.draws < 1:
        raise UserError("--draws must be >= 1")
    teacher = shipped_checkpoint(args.dataset, args.variant, args.preset)
    print(f"distilling {teacher.name} into a one-step sampler on {args.dataset} ({args.draws} teacher samples "
          f"per training frame)")
    distil(teacher, args.dataset, draws=args.draws, out_dir=args.out, export_dir=args.export_dir,
           resume=not args.no_resume, max_minutes=args.minutes)
    return 0


def cmd_validate(args) -> int:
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


def cmd_claims(args) -> int:
    from pathlib import Path

    from studyutils.study import claims

    if args.figures is not None and not Path(args.figures).is_dir():
        raise UserError(f"figures folder {args.figures} does not exist (run `make figures` first)")
    rows = claims.write(args.figures)
    print(claims.markdown(rows))
    return 0


def cmd_site(args) -> int:
    from studyutils.study import site

    try:
        pages = site.build(quiet=not args.verbose)
    except site.SiteError as err:
        raise UserError(str(err)) from None
    modes = {m: sum(p.mode == m for p in pages) for m in ("full", "quick", "source")}
    print(f"site: {len(pages)} notebook pages ({modes['full']} from the full run, {modes['quick']} from a quick run, "
          f"{modes['source']} without outputs) -> {site.SITE_DIR / 'index.html'}")
    return 0
