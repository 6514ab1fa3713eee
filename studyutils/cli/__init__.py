"""Command line: ``python -m studyutils <command>``.

Commands
--------
notebooks    run notebooks through papermill (``--quick`` for the CI budget)
data         check (and fetch) every file of the data registry
train        train a reconstruction model on a simulated dataset (resumable)
distill      distil a diffusion checkpoint's sampler into one network evaluation per frame (resumable)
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

from studyutils.cli.errors import USER_ERRORS, UserError, one_line
from studyutils.cli.study import cmd_claims, cmd_data, cmd_distill, cmd_notebooks, cmd_site, cmd_train, cmd_validate
from studyutils.cli.survey import cmd_map, cmd_reconstruct
from studyutils.study.config import UPSAMPLERS, VARIANTS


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
    nb.set_defaults(func=cmd_notebooks)
    data = sub.add_parser("data", help="check and fetch the registry's data files")
    data.set_defaults(func=cmd_data)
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
    tr.set_defaults(func=cmd_train)
    di = sub.add_parser("distill", help="distil a checkpoint's sampler into one network evaluation per frame")
    di.add_argument("--dataset", choices=("ur", "rm"), required=True)
    di.add_argument("--variant", choices=VARIANTS, default="ours", help="the teacher's variant (default ours)")
    di.add_argument("--preset", default="full", help="quick | full | paper")
    di.add_argument("--draws", type=int, default=2, help="teacher samples per training frame (default 2)")
    di.add_argument("--minutes", type=float, default=None, help="wall-time budget (default: the recipe's)")
    di.add_argument("--out", default=None, help="run folder (default build/train/<name>)")
    di.add_argument("--export-dir", default=None, help="where the student goes (default data/checkpoints)")
    di.add_argument("--no-resume", action="store_true", help="start afresh even if the run folder has a checkpoint")
    di.set_defaults(func=cmd_distill)
    cl = sub.add_parser("claims", help="summarise every checked paper claim from the figures' JSON (and the README)")
    cl.add_argument("--figures", default=None, help="figures folder (default: figures/ or STUDYUTILS_FIGURES_DIR)")
    cl.set_defaults(func=cmd_claims)
    st = sub.add_parser("site", help="the study as static HTML (Sphinx + myst-nb) in build/site, from the executed "
                                     "notebooks (no re-execution, no network)")
    st.add_argument("--verbose", action="store_true", help="show Sphinx's output")
    st.set_defaults(func=cmd_site)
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
    va.set_defaults(func=cmd_validate)

    def survey_options(sp, what: str) -> None:
        sp.add_argument("--input", required=True, nargs="+",
                        help="sonar files (R2Sonic XTF, GSF, Kongsberg .all, recognised by content), folders of them, "
                             "datalists (a text file of paths, one per line), or npz frames / a PLY/PCD cloud")
        sp.add_argument("--checkpoint", default=None, required=what == "reconstruct",
                        help="a diffusion checkpoint" + ("" if what == "reconstruct" else
                                                         "; 'none' maps the soundings without reconstruction"))
        sp.add_argument("--setting", choices=("fast", "study"), default="fast",
                        help="sampler: fast (guidance 1, 3 solver steps; within 2 %% of the study setting's CD on "
                             "validation frames, tab4_runtime) or study (the checkpoint's guidance and steps); a "
                             "distilled checkpoint (`distill`) runs at its own one step whatever the setting")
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
    rc.set_defaults(func=cmd_reconstruct)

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
    mp.set_defaults(func=cmd_map)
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
        print(f"error: {one_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("interrupted: nothing was written", file=sys.stderr)
        return 130


__all__ = ["build_parser", "main"]  # UserError and USER_ERRORS are documented in cli.errors


if __name__ == "__main__":
    sys.exit(main())
