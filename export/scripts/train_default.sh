#!/usr/bin/env bash
# Reproduce models/default: SSM-generated cases → train → held-out evaluation → ONNX export.
#
# Runs on CPU (≈ 30 min of training on 2 cores; the step loop would be much faster on a GPU, but
# the code keeps to CPU by default). Every step is seeded; rerunning gives the same data and the same
# training trajectory up to floating-point non-determinism of multi-threaded CPU kernels.
#
# Usage (from anywhere):  export/scripts/train_default.sh
# Environment overrides:   N_TRAIN (300) N_TEST (40) MINUTES (30) STEPS (1800) DATA RUN OUT PY VERSION
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PY="${PY:-$ROOT/.venv/bin/python}"
DATA="${DATA:-$ROOT/generated/default-ssm}"
RUN="${RUN:-$ROOT/export/runs/default}"
OUT="${OUT:-$ROOT/models/default}"
N_TRAIN="${N_TRAIN:-300}"
N_TEST="${N_TEST:-40}"
MINUTES="${MINUTES:-30}"
STEPS="${STEPS:-1800}"
VERSION="${VERSION:-1.0.0}"
CLI=("$PY" -m crownsmith_train.cli)
cd "$ROOT"

echo "== 1/4 data: $N_TRAIN training + $N_TEST held-out SSM cases under $DATA"
# Training cases: seeds 1000 … 1000+N_TRAIN, except seed 1190 (FDI 42), on which the SSM generator
# did not finish at the time of writing (reported); generated in two runs and merged so that the
# data of models/default is reproduced exactly for the default N_TRAIN = 300.
if [ ! -d "$DATA/train" ] || [ "$(ls "$DATA/train" | grep -c '^ssm-')" -lt "$((N_TRAIN - 1))" ]; then
    if [ "$N_TRAIN" -gt 190 ]; then
        nice -n 10 "${CLI[@]}" generate-data --source ssm --n 190 --seed 1000 --fdi all --crop-mm 16 --out "$DATA/train" --quiet
        nice -n 10 "${CLI[@]}" generate-data --source ssm --n "$((N_TRAIN - 190))" --seed 1191 --fdi all --crop-mm 16 --out "$DATA/train_b" --quiet
        mv "$DATA"/train_b/ssm-* "$DATA/train/" && rm -rf "$DATA/train_b"
    else
        nice -n 10 "${CLI[@]}" generate-data --source ssm --n "$N_TRAIN" --seed 1000 --fdi all --crop-mm 16 --out "$DATA/train" --quiet
    fi
fi
[ -f "$DATA/heldout/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source ssm --n "$N_TEST" --seed 900000 --fdi all --crop-mm 16 --out "$DATA/heldout" --quiet

echo "== 2/4 train ($MINUTES min max, $STEPS steps max) → $RUN"
RESUME=()
[ -f "$RUN/checkpoint.pt" ] && RESUME=(--resume)
nice -n 10 "${CLI[@]}" train --config export/crownsmith_train/configs/default.yaml --data "$DATA/train" \
    --out "$RUN" --max-minutes "$MINUTES" --max-steps "$STEPS" "${RESUME[@]}"

echo "== 3/4 evaluate on the held-out split (model vs template baseline)"
CKPT="$RUN/best.pt"
[ -f "$CKPT" ] || CKPT="$RUN/checkpoint.pt"
nice -n 10 "${CLI[@]}" evaluate --model "$CKPT" --data "$DATA/heldout" --train-data "$DATA/train" --out "$RUN/eval_heldout.json"

echo "== 4/4 export → $OUT"
nice -n 10 "${CLI[@]}" export --checkpoint "$CKPT" --out "$OUT" --eval-data "$DATA/heldout" --train-data "$DATA/train" --version "$VERSION"
