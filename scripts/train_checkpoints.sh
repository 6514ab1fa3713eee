#!/usr/bin/env bash
# Every full-preset training run behind the shipped checkpoints of data/checkpoints/, in two
# lanes of one-thread runs (two one-thread runs use 2 cores better than one two-thread run).
# Each run resumes from build/train/<name>/last.pt and is skipped when its checkpoint exists, so
# the script can be stopped and restarted. Usage: scripts/train_checkpoints.sh [A|B] (default: both).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 STUDYUTILS_DATA_MIRROR="${STUDYUTILS_DATA_MIRROR:-$(realpath ../shared/data/real)}"
PY=.venv/bin/python
mkdir -p build/logs

run() {  # run <dataset> <variant> <checkpoint stem> [train args...]
    local ds=$1 variant=$2 stem=$3; shift 3
    if [[ -f data/checkpoints/$stem.pt ]]; then echo "have $stem"; return; fi
    echo "$(date +%T) start $stem"
    $PY -m studyutils train --dataset "$ds" --variant "$variant" --preset full "$@" > "build/logs/train_$stem.log" 2>&1
    echo "$(date +%T) done  $stem"
}

lane_a() {
    run ur ours ur_ours_full --minutes 30           # shipped in session 1 (3,728 steps; the Fig. 6 reference)
    run ur lidiff ur_lidiff_full --minutes 30       # (4,477 steps)
    run ur pudm ur_pudm_full --minutes 20
    run ur ours_s ur_ours_s_full --steps 3728 --minutes 45   # Table II: the step count of Ours
    run ur gradpu ur_gradpu_full --minutes 12
    run rm gradpu rm_gradpu_full --minutes 12
    # Fig. 6: one setting changed, the same 3,728 steps as Ours
    run ur ours ur_ours_full_sweep_depth3 --steps 3728 --minutes 60 --tag sweep_depth3 --set model.attention_depth=3
    run ur ours ur_ours_full_sweep_voxel1.0 --steps 3728 --minutes 60 --tag sweep_voxel1.0 --set model.voxel_m=1.0
}

lane_b() {
    run rm ours rm_ours_full --minutes 25
    run rm lidiff rm_lidiff_full --minutes 25
    run rm pudm rm_pudm_full --minutes 20
    run ur ours_t ur_ours_t_full --steps 3728 --minutes 45
    run ur pointr ur_pointr_full --minutes 12
    run rm pointr rm_pointr_full --minutes 12
    run ur ours ur_ours_full_sweep_depth2 --steps 3728 --minutes 60 --tag sweep_depth2 --set model.attention_depth=2
    run ur ours ur_ours_full_sweep_voxel0.35 --steps 3728 --minutes 60 --tag sweep_voxel0.35 --set model.voxel_m=0.35
}

case "${1:-both}" in
    A) lane_a ;;
    B) lane_b ;;
    both) lane_a & lane_b & wait ;;
    *) echo "usage: $0 [A|B]" >&2; exit 2 ;;
esac
