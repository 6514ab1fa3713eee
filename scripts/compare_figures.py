"""Compare the numbers of two figure folders (or two figure JSONs), timings aside.

    .venv/bin/python scripts/compare_figures.py OLD NEW [--rtol 1e-6] [--atol 1e-12] [--stem NAME ...]

OLD and NEW are folders of figure JSONs (``figures/``, a rerun's ``figures/``) or two JSON
files. Every number under ``numbers`` is compared leaf by leaf (the same keys, lists of the
same length, strings and booleans equal, numbers within ``atol + rtol * |old|``); the
``provenance`` (commit, machine, packages, dates) is not. Timings and memory (keys such as
``median_ms``, ``wall_s``, ``peak_mb``, ``ms_all``: :func:`is_timing`) are left out: they
belong to the machine, not to the code. Prints one line per JSON (``same``, or the count of
differences and the largest relative one) and each difference's path; exits 1 when any JSON
differs, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

TIMING_WORDS = {"ms", "s", "sec", "secs", "seconds", "min", "minutes", "mb", "wall", "time", "times", "timed",
                "timing", "elapsed", "speedup"}
"""Words (between underscores) of the keys whose values are timings or memory: ``median_ms``,
``p10_ms``, ``wall_s``, ``peak_mb``, ``ms_all``, ``train_min``, ``speedup``..."""
MACHINE_KEYS = {"threads", "repeats", "cpus", "processor", "machine", "python", "omp_threads"}
"""Keys of the machine's facts."""


def is_timing(key: str) -> bool:
    """Whether a JSON key names a timing, a memory size or a machine fact (left out of the comparison)."""
    k = str(key).lower()
    return k in MACHINE_KEYS or bool(TIMING_WORDS & set(re.split(r"[^a-z0-9]+", k)))


def differences(old, new, rtol: float = 1e-6, atol: float = 1e-12, path: str = "") -> list[tuple[str, str, float]]:
    """``(path, what, relative difference)`` for every leaf where ``new`` differs from ``old``."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            if is_timing(k):
                continue
            p = f"{path}.{k}" if path else str(k)
            if k not in old or k not in new:
                out.append((p, "only in " + ("new" if k not in old else "old"), math.inf))
            else:
                out += differences(old[k], new[k], rtol, atol, p)
        return out
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return [(path, f"length {len(old)} -> {len(new)}", math.inf)]
        return [d for i, (a, b) in enumerate(zip(old, new)) for d in differences(a, b, rtol, atol, f"{path}[{i}]")]
    numeric = (int, float)
    if isinstance(old, numeric) and isinstance(new, numeric) and not isinstance(old, bool) and not isinstance(new, bool):
        a, b = float(old), float(new)
        if (math.isnan(a) and math.isnan(b)) or a == b or abs(b - a) <= atol + rtol * abs(a):
            return []
        rel = abs(b - a) / abs(a) if a else math.inf
        return [(path, f"{old!r} -> {new!r}", rel)]
    return [] if old == new else [(path, f"{old!r} -> {new!r}", math.inf)]


def _pairs(old: Path, new: Path, stems: list[str]) -> list[tuple[str, Path, Path]]:
    if old.is_file() and new.is_file():
        return [(old.stem, old, new)]
    if not (old.is_dir() and new.is_dir()):
        raise ValueError(f"compare two folders or two JSON files, got {old} and {new}")
    names = sorted({p.stem for p in new.glob("*.json")} & {p.stem for p in old.glob("*.json")})
    if stems:
        missing = sorted(set(stems) - set(names))
        if missing:
            raise ValueError(f"not in both folders: {', '.join(missing)}")
        names = [n for n in names if n in stems]
    return [(n, old / f"{n}.json", new / f"{n}.json") for n in names]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--atol", type=float, default=1e-12)
    ap.add_argument("--stem", action="append", default=[], help="only this figure (repeatable)")
    ap.add_argument("--show", type=int, default=20, help="differences listed per JSON (default 20)")
    a = ap.parse_args(argv)
    try:
        pairs = _pairs(a.old, a.new, a.stem)
        loaded = [(n, json.loads(o.read_text()).get("numbers"), json.loads(w.read_text()).get("numbers"))
                  for n, o, w in pairs]
    except (ValueError, OSError, json.JSONDecodeError) as err:
        print(f"compare_figures: {err}", file=sys.stderr)
        return 2
    if not loaded:
        print("compare_figures: no figure JSON in both", file=sys.stderr)
        return 2
    differ = 0
    for name, old, new in loaded:
        diffs = differences(old, new, a.rtol, a.atol)
        if not diffs:
            print(f"{name}: same")
            continue
        differ += 1
        worst = max(d[2] for d in diffs)
        print(f"{name}: {len(diffs)} difference(s), largest relative {worst:.3g}")
        for p, what, _ in diffs[: a.show]:
            print(f"  {p}: {what}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
