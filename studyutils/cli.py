"""Command line: ``python -m studyutils <command>``.

Commands
--------
notebooks    run notebooks through papermill (``--quick`` for the CI budget)
data         check (and fetch) every file of the data registry
train        train a reconstruction model on a simulated dataset (resumable)
reconstruct  densify sonar frames with a checkpoint (npz or PLY in, npz or PLY out)
validate     choose the guidance weight and solver steps of a checkpoint on the validation split
"""

from __future__ import annotations

import argparse
import sys

from studyutils.study.config import UPSAMPLERS, VARIANTS


def _cmd_notebooks(args) -> int:
    from studyutils.study.notebooks import run_all

    params = {"SEED": args.seed} if args.seed is not None else None
    timings = run_all(quick=args.quick, names=args.names, parameters=params)
    total = sum(t for _, t in timings)
    print(f"all {len(timings)} notebook(s) ran in {total:.1f} s")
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
    return 1 if failed else 0


def _cmd_train(args) -> int:
    from dataclasses import replace

    from studyutils.recon.train import train, with_variant
    from studyutils.study.config import get_preset, override

    base = get_preset(args.preset, seed=args.seed)
    upsampler = args.variant in UPSAMPLERS
    cfg = base if upsampler else with_variant(base, args.variant)
    overrides = {k: v for k, v in (("max_minutes", args.minutes), ("max_steps", args.steps)) if v is not None}
    if overrides:
        cfg = replace(cfg, train=replace(cfg.train, **overrides))
    if args.set and not args.tag:
        raise SystemExit("--set changes the model: give the run a --tag so it does not overwrite the preset's checkpoint")
    cfg = override(cfg, args.set or [])
    print(f"training variant {args.variant} on {args.dataset} ({args.preset} preset, seed {args.seed}); "
          f"at most {cfg.train.max_minutes} min / {cfg.train.max_steps} steps"
          + (f"; overrides {', '.join(args.set)} (tag {args.tag})" if args.set else ""))
    if upsampler:
        if args.set:
            raise SystemExit("--set applies to the diffusion model's variants, not to gradpu / pointr")
        from studyutils.recon import upsamplers

        upsamplers.train(cfg, args.dataset, args.variant, out_dir=args.out, resume=not args.no_resume,
                         export_dir=args.export_dir)
        return 0
    train(cfg, args.dataset, out_dir=args.out, resume=not args.no_resume, export_dir=args.export_dir,
          tag=args.tag or "")
    return 0


def _cmd_validate(args) -> int:
    import time

    from studyutils.recon import validation
    from studyutils.recon.train import checkpoint_meta, shipped_checkpoint, with_variant
    from studyutils.study.config import get_preset

    cfg = with_variant(get_preset(args.preset, seed=args.seed), args.variant)
    ckpt = shipped_checkpoint(args.dataset, args.variant, args.preset)
    if not ckpt.is_file():
        raise SystemExit(f"error: no checkpoint {ckpt}; train it first (`python -m studyutils train`)")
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
    from studyutils.study import claims

    rows = claims.write(args.figures)
    print(claims.markdown(rows))
    return 0


def _read_frames(path):
    """Frames and poses from an npz (points, frame, poses) or a single-frame PLY/PCD."""
    import numpy as np

    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"error: input {path} does not exist")
    if path.suffix.lower() in (".ply", ".pcd"):
        import open3d as o3d

        pts = np.asarray(o3d.io.read_point_cloud(str(path)).points, dtype=np.float64)
        return [pts], np.eye(4)[None]
    with np.load(path) as f:
        missing = [k for k in ("points", "frame", "poses") if k not in f.files]
        if missing:
            raise SystemExit(f"error: {path} lacks {missing}; it needs points (M, 3), frame (M,), poses (F, 4, 4)")
        points, frame, poses = f["points"], f["frame"], f["poses"]
    if points.ndim != 2 or points.shape[1] != 3 or frame.shape != (len(points),):
        raise SystemExit(f"error: points must be (M, 3) and frame (M,), got {points.shape} and {frame.shape}")
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise SystemExit(f"error: poses must be (F, 4, 4), got {poses.shape}")
    if not np.isfinite(points).all():
        raise SystemExit(f"error: {int((~np.isfinite(points)).any(1).sum())} points are NaN or inf")
    frames = [points[frame == i] for i in range(len(poses))]
    empty = [i for i, f in enumerate(frames) if len(f) == 0]
    if empty:
        raise SystemExit(f"error: frame(s) {empty[:10]} hold no point")
    if frame.min() < 0 or frame.max() >= len(poses):
        raise SystemExit(f"error: frame ids must lie in 0..{len(poses) - 1}")
    return frames, poses


def _cmd_reconstruct(args) -> int:
    import time
    from pathlib import Path

    import numpy as np

    from studyutils.recon.train import load_checkpoint, reconstruct_survey

    if args.points is not None and args.points < 1:
        raise SystemExit(f"error: --points must be at least 1, got {args.points}")
    recon, cfg, payload = load_checkpoint(args.checkpoint)
    frames, poses = _read_frames(args.input)
    device = next(recon.net.parameters()).device
    n_out = args.points or recon.m
    print(f"checkpoint {args.checkpoint}: variant {cfg.model.variant}, {cfg.preset} preset, trained "
          f"{payload['meta'].get('step')} steps; every gated input point conditions its frame; "
          f"{n_out} points out per frame; network on {device}")
    print(f"reconstructing {len(frames)} frame(s) from {args.input} with {args.steps or cfg.model.sample_steps} "
          f"solver steps, guidance {cfg.model.guidance if args.guidance is None else args.guidance}, seed {args.seed}")
    start = time.perf_counter()
    out = reconstruct_survey(recon, frames, poses, seed=args.seed, steps=args.steps, guidance=args.guidance,
                             progress=True, points=n_out)
    took = time.perf_counter() - start
    dest = Path(args.output)
    if dest.suffix.lower() in (".ply", ".pcd"):
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(out)))
        o3d.io.write_point_cloud(str(dest), pcd)
    else:
        np.savez(dest, points=np.concatenate(out).astype(np.float32),
                 frame=np.repeat(np.arange(len(out)), [len(o) for o in out]))
    print(f"wrote {sum(len(o) for o in out)} points to {dest} ({took / len(out):.2f} s per frame)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studyutils", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    nb = sub.add_parser("notebooks", help="run notebooks headless through papermill")
    nb.add_argument("names", nargs="*", help="notebook stems (default: all)")
    nb.add_argument("--quick", action="store_true", help="quick mode: CI budget, figures to build/figures")
    nb.add_argument("--seed", type=int, default=None, help="override the notebooks' SEED")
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
    tr.add_argument("--out", default=None, help="run folder (default build/train/<name>)")
    tr.add_argument("--export-dir", default=None, help="where the final checkpoint goes (default data/checkpoints)")
    tr.add_argument("--no-resume", action="store_true", help="start afresh even if the run folder has a checkpoint")
    tr.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                    help="override one config field, e.g. model.attention_depth=2 (repeatable; needs --tag)")
    tr.add_argument("--tag", default=None, help="suffix of the run and checkpoint name, e.g. depth2")
    tr.set_defaults(func=_cmd_train)
    cl = sub.add_parser("claims", help="summarise every checked paper claim from the figures' JSON (and the README)")
    cl.add_argument("--figures", default=None, help="figures folder (default: figures/ or STUDYUTILS_FIGURES_DIR)")
    cl.set_defaults(func=_cmd_claims)
    va = sub.add_parser("validate", help="choose guidance and solver steps on the validation split")
    va.add_argument("--dataset", choices=("ur", "rm"), required=True)
    va.add_argument("--variant", choices=VARIANTS, default="ours")
    va.add_argument("--preset", default="full", help="quick | full | paper")
    va.add_argument("--seed", type=int, default=0)
    va.add_argument("--guidance", type=float, nargs="+", default=[1.0, 2.0, 4.0, 6.0])
    va.add_argument("--guidance-steps", type=int, default=10, help="solver steps of the guidance stage")
    va.add_argument("--steps", type=int, nargs="+", default=[3, 5, 10, 20], help="the largest is the reference")
    va.add_argument("--stride", type=int, default=4, help="every k-th validation frame")
    va.add_argument("--tolerance", type=float, default=0.0,
                    help="fewest steps with CD within this share of the most steps' CD (0: the most accurate "
                         "setting, the study default; tab4_runtime makes the 2 %% runtime choice)")
    va.set_defaults(func=_cmd_validate)

    rc = sub.add_parser("reconstruct", help="densify sonar frames with a checkpoint")
    rc.add_argument("--checkpoint", required=True)
    rc.add_argument("--input", required=True, help="npz with points (M,3), frame (M,), poses (F,4,4), or a PLY/PCD")
    rc.add_argument("--output", required=True, help="npz (points, frame) or PLY/PCD")
    rc.add_argument("--steps", type=int, default=None)
    rc.add_argument("--guidance", type=float, default=None)
    rc.add_argument("--seed", type=int, default=0)
    rc.add_argument("--points", type=int, default=None,
                    help="output points per frame (default: the checkpoint preset's r x N)")
    rc.set_defaults(func=_cmd_reconstruct)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
