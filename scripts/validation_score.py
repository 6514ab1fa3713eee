"""The training loop's validation score of shipped checkpoints: mean CD on the preset's
``validate_frames`` validation frames (evenly spaced), the number a training run with validation
logs, so that a longer run can be compared with the checkpoint it would replace.

Usage: .venv/bin/python scripts/validation_score.py rm ours [--preset full] [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
import json
import time

from studyutils.recon import checkpoint, methods, upsamplers
from studyutils.sim import dataset as dsm
from studyutils.study.config import UPSAMPLERS, get_preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("family", choices=("ur", "rm"))
    ap.add_argument("method")
    ap.add_argument("--preset", default="full")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    args = ap.parse_args()
    cfg = get_preset(args.preset)
    path = args.checkpoint or methods.checkpoint_path(args.method, cfg, args.family)
    model = (upsamplers.load(path)[0] if args.method in UPSAMPLERS else checkpoint.load_checkpoint(path)[0])
    ds = dsm.build_dataset(cfg, args.family, progress=False)
    frames = methods.validation_frames(ds, cfg.train.validate_frames)
    t0 = time.perf_counter()
    score = methods.validation_score(args.method, model, ds, frames, cfg)
    print(json.dumps({"checkpoint": str(path), "frames": [int(i) for i in frames], "validation_cd_m": round(score, 5),
                      "seconds": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    try:
        main()
    except (FileNotFoundError, ValueError) as err:  # a missing checkpoint, a wrong method: one line
        raise SystemExit(f"error: {err}") from None
