"""Command line: ``python -m studyutils <command>``.

Commands
--------
notebooks   run notebooks through papermill (``--quick`` for the CI budget)
data        check (and fetch) every file of the data registry
"""

from __future__ import annotations

import argparse
import sys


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
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
