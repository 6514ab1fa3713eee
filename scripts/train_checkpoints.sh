#!/usr/bin/env bash
# Every full-preset training run behind the shipped checkpoints of data/checkpoints/ (the
# preset of 4,000 points in, 20,000 out), in two lanes of one-thread runs (two one-thread runs use
# 2 cores better than one two-thread run). Each run resumes from build/train/<name>/last.pt and
# is skipped when its checkpoint exists, so the script can be stopped and restarted.
# Usage: scripts/train_checkpoints.sh [A|B|longer|pretrained|context|distilled] (default: both; context: the
# temporal-context models; distilled: the one-step samplers distilled from them; longer: the
# continued runs; pretrained: the RMTerrain-like fine-tunings of the URTerrain-like models,
# the RMTerrain-like PUDM with validation and the second runs of Ours-S and Ours-T).
# After a diffusion model of Table I is (re)trained, choose its sampling settings on the
# validation split: .venv/bin/python -m studyutils validate --dataset ur --variant ours
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 STUDYUTILS_DATA_MIRROR="${STUDYUTILS_DATA_MIRROR:-$(realpath ../shared/data/real)}"
PY=${PY:-.venv/bin/python}
mkdir -p build/logs

run() {  # run <dataset> <variant> <checkpoint stem> [train args...]
    local ds=$1 variant=$2 stem=$3; shift 3
    if [[ -f data/checkpoints/$stem.pt ]]; then echo "have $stem"; return; fi
    echo "$(date +%T) start $stem"
    $PY -m studyutils train --dataset "$ds" --variant "$variant" --preset full "$@" > "build/logs/train_$stem.log" 2>&1
    echo "$(date +%T) done  $stem"
}

longer() {  # longer <dataset> <variant> <checkpoint stem> [train args...]: the continued runs
    # resume build/train/<stem>/last.pt (or start afresh) with validation; the export goes to
    # build/export and replaces the shipped checkpoint only when its validation CD is lower
    # (scripts/validation_score.py prints the shipped one's). Always runs (no skip).
    local ds=$1 variant=$2 stem=$3; shift 3
    echo "$(date +%T) longer $stem"
    $PY -m studyutils train --dataset "$ds" --variant "$variant" --preset full --export-dir build/export "$@" \
        > "build/logs/train_${stem}_longer.log" 2>&1
    echo "$(date +%T) done   $stem"
}

ours_steps() {  # the step count of the shipped Ours: Table II and Fig. 6 train to the same
    $PY -c "import json; print(json.load(open('data/checkpoints/ur_ours_paper_full.json'))['meta']['step'])"
}

lane_a() {
    run ur ours ur_ours_paper_full --name ur_ours_paper_full --minutes 40   # Ours (paper): no past frames
    run rm ours rm_ours_paper_full --name rm_ours_paper_full --minutes 30
    run ur gradpu ur_gradpu_full --minutes 12
    local s; s=$(ours_steps)
    run ur ours_s ur_ours_s_full --steps "$s" --minutes 60      # Table II (took 41 min)
    run ur pudm ur_pudm_full --minutes 30                       # trained on a shared core
    run ur pointr ur_pointr_full --minutes 15                   # trained on a shared core
    run ur ours ur_ours_paper_full_sweep_depth3 --name ur_ours_paper_full_sweep_depth3 --steps "$s" --minutes 60 --tag sweep_depth3 --set model.attention_depth=3   # took 29 min on a shared core
    run ur ours ur_ours_paper_full_sweep_voxel1.0 --name ur_ours_paper_full_sweep_voxel1.0 --steps "$s" --minutes 60 --tag sweep_voxel1.0 --set model.voxel_m=1.0   # took 35 min on a shared core
}

lane_b() {
    run ur lidiff ur_lidiff_full --minutes 40
    run rm lidiff rm_lidiff_full --minutes 30
    run rm gradpu rm_gradpu_full --minutes 12
    local s; s=$(ours_steps)
    run ur ours_t ur_ours_t_full --steps "$s" --minutes 60      # Table II
    run rm pudm rm_pudm_full --minutes 30                       # trained on a shared core
    run rm pointr rm_pointr_full --minutes 12                   # trained on a shared core
    run ur ours ur_ours_paper_full_sweep_depth2 --name ur_ours_paper_full_sweep_depth2 --steps "$s" --minutes 60 --tag sweep_depth2 --set model.attention_depth=2   # took 33 min on a shared core
    run ur ours ur_ours_paper_full_sweep_voxel0.35 --name ur_ours_paper_full_sweep_voxel0.35 --steps "$s" --minutes 75 --tag sweep_voxel0.35 --set model.voxel_m=0.35   # took 55 min on a shared core
}

lane_longer() {  # the continued runs (validation every 1000 / 500 steps, patience 3)
    # each RM run's export scored above the shipped run's on validation: it ships as <stem>_run2
    # (a second run, to measure the spread of training; tab1 "A second training run")
    { longer rm ours rm_ours_paper_full --name rm_ours_paper_full --minutes 120    # from scratch (its first run kept no last.pt)
      longer ur ours ur_ours_paper_full_run2 --name ur_ours_paper_full_run2 --steps "$(ours_steps)" --minutes 120 --validate-every 0 --tag run2
      longer rm pointr rm_pointr_full --minutes 32 --validate-every 500; } &   # from its 810 steps
    { longer ur pointr ur_pointr_full --minutes 39.4 --validate-every 500   # from its 775 steps; stopped at
                                                   # 39.4 min to free the core for the RM LiDiff
      longer rm lidiff rm_lidiff_full --minutes 120   # from scratch, so RM Ours and LiDiff train alike
      longer ur lidiff ur_lidiff_full_run2 --steps 4866 --minutes 120 --validate-every 0 --tag run2  # the shipped LiDiff's steps
      longer ur pudm ur_pudm_full --minutes 55 --validate-every 500; } &   # from its 2,336 steps
    wait
}

lane_pretrained() {  # the URTerrain-like Ours and LiDiff fine-tuned on RMTerrain-like
    # (tab1 "Pre-trained on URTerrain-like"): the UR checkpoint's weights, the lr at its floor
    # (1e-4, where the UR runs ended), validation every 500 steps from step 0 (the start competes)
    longer rm pudm rm_pudm_full --no-resume --minutes 55 --validate-every 500 &  # from scratch (no last.pt
    # of its lane-B run); ships only if its validation CD beats the shipped one's
    for v in ours_s ours_t; do  # tab2's second runs: the same steps as the shipped Ours, no validation
        run ur $v ur_${v}_full_run2 --tag run2 --steps "$(ours_steps)" --minutes 120 --validate-every 0 &
    done
    run rm ours rm_ours_paper_full_ftur --name rm_ours_paper_full_ftur --tag ftur \
        --init data/checkpoints/ur_ours_paper_full.pt --set train.lr=0.0001 --validate-every 500 --minutes 35 &
    run rm lidiff rm_lidiff_full_ftur --tag ftur --init data/checkpoints/ur_lidiff_full.pt --set train.lr=0.0001 \
        --validate-every 500 --minutes 35 &
    wait
}

lane_context() {  # the study's Ours (docs/temporal_context.md): Ours (paper) fine-tuned with k ~ U{0..4}
    # past frames joined to its condition (model.past_frames=4), validated every 500 steps from
    # step 0 on 1,000-return validation frames with their 4 past frames (tag ctx4: the run's
    # random streams; the checkpoint ships as <set>_ours_full)
    for fam in ur rm; do
        run $fam ours ${fam}_ours_full --name ${fam}_ours_full --tag ctx4 --set model.past_frames=4 \
            --set train.validate_density=1000 --set train.lr=0.0003 --init data/checkpoints/${fam}_ours_paper_full.pt \
            --validate-every 500 --minutes 50 &
    done
    wait
    for fam in ur rm; do  # second runs: the same fine-tuning of Ours (paper)'s second training run
        run $fam ours ${fam}_ours_full_run2 --name ${fam}_ours_full_run2 --tag ctx4_run2 --set model.past_frames=4 \
            --set train.validate_density=1000 --set train.lr=0.0003 --init data/checkpoints/${fam}_ours_paper_full_run2.pt \
            --validate-every 500 --minutes "$([[ $fam == ur ]] && echo 50 || echo 30)" &   # as run: UR 50, RM 30 min at most
    done
    wait
}

lane_distilled() {  # the distilled samplers (docs/model.md, "The distilled sampler"): the study's Ours at its
    # study sampler (w = 4, 10 steps) distilled into one step at w = 1 from 3 starts per point the merge
    # adds (distill.STUDENT_SAMPLER); teacher pools of about 270
    # samples per set (UR: one per training frame, RM: two), 25 min of distillation, validated every 250 steps
    for preset in full quick; do
        for fam in ur rm; do
            stem=${fam}_ours_${preset}_distilled
            if [[ -f data/checkpoints/$stem.pt ]]; then echo "have $stem"; continue; fi
            $PY -m studyutils distill --dataset $fam --preset $preset --draws "$([[ $fam == ur ]] && echo 1 || echo 2)" \
                $([[ $preset == full ]] && echo --minutes 25) > "build/logs/distill_$stem.log" 2>&1 &
        done
        wait
    done
}

case "${1:-both}" in
    A) lane_a ;;
    B) lane_b ;;
    longer) lane_longer ;;
    pretrained) lane_pretrained ;;
    context) lane_context ;;
    distilled) lane_distilled ;;
    both) lane_a & lane_b & wait ;;
    *) echo "usage: $0 [A|B|longer|pretrained|context|distilled]" >&2; exit 2 ;;
esac
