#!/usr/bin/env bash
# Reproduce models/default: SSM-generated cases → train → held-out evaluation → ONNX export.
#
# Runs on CPU: about 55 min of training on a shared 2-core machine (30 min phase 1 + 25 min phase 2,
# 1 torch thread); the step loop would be far faster on a GPU, but the code keeps to CPU by default.
# Every step is seeded and both phases stop at fixed steps, so a rerun gives the same data and the
# same trajectory up to floating-point non-determinism of CPU kernels.
#
# Usage (from anywhere):  export/scripts/train_default.sh
# Environment overrides:   N_TRAIN (300) N_TEST (40) STOP1 (1534) STOP2 (2905) DATA RUN OUT PY VERSION
#                          SHAPE_SOURCE (ssm for VERSION 1.*, else anatomical)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PY="${PY:-$ROOT/.venv/bin/python}"
DATA="${DATA:-}"
RUN="${RUN:-$ROOT/export/runs/default}"
OUT="${OUT:-$ROOT/models/default}"
N_TRAIN="${N_TRAIN:-300}"
N_TEST="${N_TEST:-40}"
VERSION="${VERSION:-1.1.0}"
# crowns of the training data: ssm (rebuilt from the SSM points, model 1.x) or anatomical (model 2.x)
case "$VERSION" in 1.*) DEFAULT_SHAPES=ssm ;; *) DEFAULT_SHAPES=anatomical ;; esac
SHAPE_SOURCE="${SHAPE_SOURCE:-$DEFAULT_SHAPES}"
[ -n "$DATA" ] || { [ "$SHAPE_SOURCE" = ssm ] && DATA="$ROOT/generated/default-ssm" || DATA="$ROOT/generated/default-anat"; }
CLI=("$PY" -m crownsmith_train.cli)
cd "$ROOT"

echo "== 1/4 data: $N_TRAIN training + $N_TEST held-out cases ($SHAPE_SOURCE crowns) + the real held-out set under $DATA"
if [ "$SHAPE_SOURCE" = ssm ]; then
    # Model 1.x: crowns rebuilt from the SSM points. Training cases: seeds 1000 … 1000+N_TRAIN, except
    # seed 1190 (FDI 42), on which the SSM generator did not finish at the time of writing (reported);
    # generated in two runs and merged so that the data of model 1.1.0 is reproduced exactly for the
    # default N_TRAIN = 300.
    if [ ! -d "$DATA/train" ] || [ "$(ls "$DATA/train" | grep -c '^ssm-')" -lt "$((N_TRAIN - 1))" ]; then
        if [ "$N_TRAIN" -gt 190 ]; then
            nice -n 10 "${CLI[@]}" generate-data --source ssm --shape-source ssm --n 190 --seed 1000 --fdi all --crop-mm 16 --out "$DATA/train" --quiet
            nice -n 10 "${CLI[@]}" generate-data --source ssm --shape-source ssm --n "$((N_TRAIN - 190))" --seed 1191 --fdi all --crop-mm 16 --out "$DATA/train_b" --quiet
            mv "$DATA"/train_b/ssm-* "$DATA/train/" && rm -rf "$DATA/train_b"
        else
            nice -n 10 "${CLI[@]}" generate-data --source ssm --shape-source ssm --n "$N_TRAIN" --seed 1000 --fdi all --crop-mm 16 --out "$DATA/train" --quiet
        fi
    fi
else
    # Model 2.x: anatomical crowns — the real crown meshes of reference dentition 0 varied by the SSM
    # (export/README.md). About 1.9 s CPU per case after ~15 s of registration: 300 cases ≈ 10 min,
    # 600 ≈ 19 min on one free core (4-5x longer wall time on a loaded machine); ~4 MB per case on disk. index.json is written last, so its presence marks a
    # finished run (a degenerate draw is redrawn; one that still fails is skipped and reported).
    [ -f "$DATA/train/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source ssm --shape-source anatomical \
        --n "$N_TRAIN" --seed 1000 --fdi all --crop-mm 16 --out "$DATA/train" --quiet
fi
[ -f "$DATA/heldout/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source ssm --shape-source "$SHAPE_SOURCE" \
    --n "$N_TEST" --seed 900000 --fdi all --crop-mm 16 --out "$DATA/heldout" --quiet
# The real held-out set: reference dentition 1 (never in training), one case per tooth, ~40 s.
[ -f "$DATA/heldout-real/index.json" ] || nice -n 10 "${CLI[@]}" heldout-data --out "$DATA/heldout-real" --crop-mm 16 --quiet

echo "== 2/4 train → $RUN (phase 1: default.yaml; phase 2: default_ft.yaml, resumed)"
# Phase 1: 30 min on the reference machine = 1534 steps of the 1800-step cosine schedule.
# Phase 2: resumed with default_ft.yaml (3200-step schedule, penetration hinge, teacher forcing 0.5).
# --stop-step makes both phases end at the same steps as the run behind models/default.
STOP1="${STOP1:-1534}"
STOP2="${STOP2:-2905}"
[ -f "$RUN/phase1/checkpoint.pt" ] || nice -n 10 "${CLI[@]}" train --config export/crownsmith_train/configs/default.yaml \
    --data "$DATA/train" --out "$RUN/phase1" --max-minutes 600 --stop-step "$STOP1"
mkdir -p "$RUN/phase2"
[ -f "$RUN/phase2/checkpoint.pt" ] || cp "$RUN/phase1/checkpoint.pt" "$RUN/phase2/checkpoint.pt"
nice -n 10 "${CLI[@]}" train --config export/crownsmith_train/configs/default_ft.yaml --data "$DATA/train" \
    --out "$RUN/phase2" --resume --max-minutes "${MINUTES2:-600}" ${STOP2:+--stop-step "$STOP2"}

echo "== 3/4 evaluate on the held-out split (model vs template baseline)"
CKPT="$RUN/phase2/best.pt"
[ -f "$CKPT" ] || CKPT="$RUN/phase2/checkpoint.pt"
nice -n 10 "${CLI[@]}" evaluate --model "$CKPT" --data "$DATA/heldout" --train-data "$DATA/train" --out "$RUN/phase2/eval_heldout.json"
# the real held-out set (reference dentition 1), per tooth group, model vs the SSM-mean template
nice -n 10 "${CLI[@]}" heldout-eval --model "$CKPT" --data "$DATA/heldout-real" --out "$RUN/phase2/eval_heldout_real.json"

echo "== 4/4 export → $OUT"
nice -n 10 "${CLI[@]}" export --checkpoint "$CKPT" --out "$OUT" --eval-data "$DATA/heldout" --train-data "$DATA/train" --version "$VERSION"
