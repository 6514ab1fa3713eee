#!/usr/bin/env bash
# Every quick-preset checkpoint of data/checkpoints/ (the ones CI's quick notebooks and tests load):
# 40 steps each, about 10 minutes for all on one core. Rerun after any change to the model code.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 STUDYUTILS_DATA_MIRROR="${STUDYUTILS_DATA_MIRROR:-$(realpath ../shared/data/real)}"
PY=${PY:-.venv/bin/python}
mkdir -p build/logs
for ds in ur rm; do
    for v in ours lidiff ours_s ours_t pudm gradpu pointr; do
        [[ $ds == rm && ( $v == ours_s || $v == ours_t ) ]] && continue
        name=${ds}_${v}_quick; [[ $v == ours ]] && name=${ds}_ours_paper_quick   # Ours (paper): no past frames
        $PY -m studyutils train --dataset $ds --variant $v --preset quick --no-resume --name $name > build/logs/train_$name.log 2>&1
        echo "trained ${ds}_${v}_quick"
    done
done
$PY -m studyutils train --dataset ur --variant ours --preset quick --no-resume --tag sweep_depth2 --name ur_ours_paper_quick_sweep_depth2 \
    --set model.attention_depth=2 > build/logs/train_ur_ours_quick_sweep_depth2.log 2>&1
$PY -m studyutils train --dataset ur --variant ours --preset quick --no-resume --tag sweep_voxel2.0 --name ur_ours_paper_quick_sweep_voxel2.0 \
    --set model.voxel_m=2.0 > build/logs/train_ur_ours_quick_sweep_voxel2.0.log 2>&1
echo "trained the quick sweep checkpoints"
for v in ours lidiff; do  # tab1's "Pre-trained on URTerrain-like" (scripts/train_checkpoints.sh pretrained)
    stem=$v; [[ $v == ours ]] && stem=ours_paper
    $PY -m studyutils train --dataset rm --variant $v --preset quick --no-resume --tag ftur --name rm_${stem}_quick_ftur \
        --init data/checkpoints/ur_${stem}_quick.pt --set train.lr=0.0001 > build/logs/train_rm_${stem}_quick_ftur.log 2>&1
done
echo "trained the quick fine-tuned checkpoints"
for v in ours lidiff ours_s ours_t; do  # tab2's "a second training run of every variant"
    stem=$v; [[ $v == ours ]] && stem=ours_paper
    $PY -m studyutils train --dataset ur --variant $v --preset quick --no-resume --tag run2 --name ur_${stem}_quick_run2 \
        > build/logs/train_ur_${stem}_quick_run2.log 2>&1
done
echo "trained the quick second runs"
for ds in ur rm; do  # the study's Ours: Ours (paper) fine-tuned with 4 past frames (scripts/train_checkpoints.sh context)
    $PY -m studyutils train --dataset $ds --variant ours --preset quick --tag ctx4 --name ${ds}_ours_quick \
        --set model.past_frames=4 --init data/checkpoints/${ds}_ours_paper_quick.pt --no-resume \
        > build/logs/train_${ds}_ours_quick.log 2>&1
done
echo "trained the quick context models"
