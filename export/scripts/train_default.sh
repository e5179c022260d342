#!/usr/bin/env bash
# Reproduce models/default: generated cases → train → held-out evaluation → ONNX export.
#
# VERSION selects the recipe (default 2.4.0, the model in models/default):
#
#   2.x  model 2.x, contract crown-completion-v2 (configs/v2.yaml): FDI input, 8,192 oriented
#        points, InfoCD + normal + smoothness + DPSR + antagonist + penetration losses, the
#        intersection loss from 70 % of the steps. Budget: ≤ 2.5 h on 2 shared CPU cores for the
#        whole script (data ≈ 15 min, training ≤ 125 min, evaluation + export ≈ 5 min). Training
#        is resumable: rerun the script after an interruption and it continues from
#        $RUN/checkpoint.pt (written every 100 steps); finished stages are skipped.
#        2.0.0 (the default until 2026-12-21) crops every scan to 16 mm around the margin (CROP_MM=16, DATA
#        generated/v2-anatomical), which leaves the lingual side of the model frame undetermined
#        on a fifth of the training cases (most upper premolars and molars: mirrored frames).
#        VERSION=2.1.0 generates whole arches instead (CROP_MM=0, DATA generated/v2-full; 65 min
#        of training on the idle machine): trained and measured, not shipped yet — 3 of the 27
#        real held-out solids then keep crossing triangles (export/README.md).
#        VERSION=2.2.0: the 2.1.0 run to its best validation (step 2000, $RUN/phase1), resumed
#        with configs/v2_ft.yaml (+ the extent loss) to step 3000 (27 min more): measured, not
#        shipped (3 held-out solids with crossings, one crown 0.11 mm in the antagonist).
#        VERSION=2.3.0: 2.2.0's phases to step 2500 (on generated/v2-full), then phase 3 on data
#        whose teeth take the SSM's full pose variation (POSE_SCALE=1.0, DATA generated/v2-pose1;
#        0.35 before, which kept every training crown near the mean inclination over its margin)
#        with configs/v2_pose.yaml to step 3500 (STEPS): measured, not shipped (export/README.md).
#        VERSION=2.4.0: as 2.3.0, but phase 3 (configs/v2_mix.yaml) trains on data without the
#        reference crowns' cervical caps (the margin on the crown's wall, not under a shelf) whose
#        upper jaws are drawn half from the labelled upper-arch scan real-arch-example
#        (SOURCES=0,2, POSE_SCALE 0.35, margins 0.3–1.5 mm above the gingiva instead of 0.3–0.8:
#        MARGIN_ABOVE, DATA generated/v2-open) to step 3500 (STEPS); measured on held-out set v2.
#        The default since 2026-12-21 (models/default).
#   1.x  models/default 1.1.0 (configs/default.yaml then default_ft.yaml), kept reproducible.
#
# Every step is seeded and training stops at a fixed step, so a rerun gives the same data and the
# same trajectory up to floating-point non-determinism of CPU kernels.
#
# Usage (from anywhere):  export/scripts/train_default.sh            # model 2.4.0
#                         VERSION=2.0.0 export/scripts/train_default.sh   (2.1.0–2.3.0 likewise)
#                         VERSION=1.1.0 export/scripts/train_default.sh
# Environment overrides (2.x): SOURCE (ssm) SHAPE_SOURCE (anatomical) CROP_MM (0; 16 for 2.0.0)
#                               POSE_SCALE (0.35; 1.0 for 2.3.0) SOURCES (0; 0,2 for 2.4.0)
#                               STOP1 (2000, 2.2+) STOP2_23 (2500) N_TRAIN (300) N_TEST (40)
#                               STEPS (3000) MINUTES (125) DATA RUN OUT PY EVAL_DATA
# Environment overrides (1.x): N_TRAIN (300) N_TEST (40) STOP1 (1534) STOP2 (2905) DATA RUN OUT PY
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PY="${PY:-$ROOT/.venv/bin/python}"
VERSION="${VERSION:-2.4.0}"
CLI=("$PY" -m crownsmith_train.cli)
cd "$ROOT"

if [[ "$VERSION" != 1.* ]]; then
    # ---- model 2.x: crown-completion-v2 ------------------------------------------------------
    SOURCE="${SOURCE:-ssm}"          # generate-data --source of the training shapes
    SHAPE_SOURCE="${SHAPE_SOURCE:-anatomical}"  # crowns: real ref-0 meshes varied by the SSM (export/README.md)
    if [ "$VERSION" = 2.0.0 ]; then
        CROP_MM="${CROP_MM:-16}"; DATA="${DATA:-$ROOT/generated/v2-$SHAPE_SOURCE}"
    elif [[ "$VERSION" == 2.1.* || "$VERSION" == 2.2.* ]]; then
        CROP_MM="${CROP_MM:-0}"; DATA="${DATA:-$ROOT/generated/v2-full}"
    elif [[ "$VERSION" == 2.3.* ]]; then
        # 2.3: each tooth's pose drawn from the SSM's full pose covariance (natural inclinations)
        CROP_MM="${CROP_MM:-0}"; POSE_SCALE="${POSE_SCALE:-1.0}"; DATA="${DATA:-$ROOT/generated/v2-pose1}"
        BASE_DATA="${BASE_DATA:-$ROOT/generated/v2-full}"; STEPS="${STEPS:-3500}"; MINUTES="${MINUTES:-170}"
        PHASE3_CONFIG=v2_pose.yaml
    else
        # 2.4+: phase 3's crowns without the reference meshes' cervical caps (the margin on the
        # crown's wall), the upper jaws drawn from dentition 0 and the real-arch-example scan
        CROP_MM="${CROP_MM:-0}"; SOURCES="${SOURCES:-0,2}"; DATA="${DATA:-$ROOT/generated/v2-open}"
        BASE_DATA="${BASE_DATA:-$ROOT/generated/v2-full}"; STEPS="${STEPS:-3500}"; MINUTES="${MINUTES:-170}"
        PHASE3_CONFIG=v2_mix.yaml; KEEP_CAPS=0; HELDOUT_VERSION=2
        MARGIN_ABOVE="${MARGIN_ABOVE:-0.3,1.5}"
    fi
    # the data of 2.0–2.3 (and of every recipe's phases 1–2) kept the cervical caps, and their
    # real held-out set was version 1
    GEN_OPTS=(--margin-above "${MARGIN_ABOVE:-0.3,0.8}")
    [ "${KEEP_CAPS:-1}" = 0 ] || GEN_OPTS+=(--keep-cervical-caps)
    HELDOUT_VERSION="${HELDOUT_VERSION:-1}"
    POSE_SCALE="${POSE_SCALE:-0.35}"
    SOURCES="${SOURCES:-0}"
    RUN="${RUN:-$ROOT/export/runs/v$VERSION}"
    OUT="${OUT:-$ROOT/models/default}"
    N_TRAIN="${N_TRAIN:-300}"
    N_TEST="${N_TEST:-40}"
    STEPS="${STEPS:-3000}"           # fixed stop step (= train.max_steps of v2.yaml, the cosine length)
    MINUTES="${MINUTES:-125}"        # training wall-clock guard, summed over resumes
    EVAL_DATA="${EVAL_DATA:-$DATA/heldout}"
    echo "== 1/4 data: $N_TRAIN training + $N_TEST held-out $SOURCE cases under $DATA"
    [ -f "$DATA/train/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source "$SOURCE" --shape-source "$SHAPE_SOURCE" --n "$N_TRAIN" \
        --seed 1000 --fdi all --crop-mm "$CROP_MM" --pose-scale "$POSE_SCALE" --sources "$SOURCES" "${GEN_OPTS[@]}" --out "$DATA/train" --jobs 2 --quiet
    [ -f "$DATA/heldout/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source "$SOURCE" --shape-source "$SHAPE_SOURCE" --n "$N_TEST" \
        --seed 900000 --fdi all --crop-mm "$CROP_MM" --pose-scale "$POSE_SCALE" --sources "$SOURCES" "${GEN_OPTS[@]}" --out "$DATA/heldout" --jobs 2 --quiet
    # The real held-out set: reference dentition 1 (never in training), one case per tooth, ~40 s.
    [ -f "$DATA/heldout-real/index.json" ] || nice -n 10 "${CLI[@]}" heldout-data --out "$DATA/heldout-real" \
        --crop-mm "$CROP_MM" --version "$HELDOUT_VERSION" --quiet
    if [[ "$VERSION" == 2.0.* || "$VERSION" == 2.1.* ]]; then
        echo "== 2/4 train → $RUN (configs/v2.yaml, stop at step $STEPS; resumes from $RUN/checkpoint.pt)"
        nice -n 10 "${CLI[@]}" train --config export/crownsmith_train/configs/v2.yaml --data "$DATA/train" \
            --out "$RUN" --resume --max-minutes "$MINUTES" --stop-step "$STEPS"
    else
        # 2.2+: phase 1 is the 2.1 run up to its best validation (step STOP1 = 2000), phase 2
        # resumes it with configs/v2_ft.yaml (+ the extent loss) for the rest of the schedule.
        # 2.3+: phase 2 stops at its best validation (step STOP2 = 2500), and phase 3 resumes it
        # on the full-pose data ($DATA) with configs/v2_pose.yaml (schedule of 4,000 steps) to
        # step STEPS (3500); phases 1–2 train on the 0.35-pose data ($BASE_DATA).
        STOP1="${STOP1:-2000}"
        BASE="$DATA"; P2="$RUN"; STOP2="$STEPS"
        if [[ "$VERSION" != 2.2.* ]]; then
            BASE="$BASE_DATA"; P2="$RUN/phase2"; STOP2="${STOP2_23:-2500}"
            [ -f "$BASE/train/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source "$SOURCE" \
                --shape-source "$SHAPE_SOURCE" --n "$N_TRAIN" --seed 1000 --fdi all --crop-mm "$CROP_MM" \
                --keep-cervical-caps --out "$BASE/train" --jobs 2 --quiet
        fi
        echo "== 2/4 train → $RUN/phase1 (configs/v2.yaml to step $STOP1), then $P2 (v2_ft.yaml to step $STOP2)"
        [ -f "$RUN/phase1/checkpoint.pt" ] && [ -f "$RUN/phase1/done" ] || {
            nice -n 10 "${CLI[@]}" train --config export/crownsmith_train/configs/v2.yaml --data "$BASE/train" \
                --out "$RUN/phase1" --resume --max-minutes "$MINUTES" --stop-step "$STOP1"
            touch "$RUN/phase1/done"; }
        mkdir -p "$P2"
        [ -f "$P2/checkpoint.pt" ] || cp "$RUN/phase1/checkpoint.pt" "$P2/checkpoint.pt"
        [ -f "$P2/done" ] || {
            nice -n 10 "${CLI[@]}" train --config export/crownsmith_train/configs/v2_ft.yaml --data "$BASE/train" \
                --out "$P2" --resume --max-minutes "$MINUTES" --stop-step "$STOP2"
            [ "$P2" = "$RUN" ] || touch "$P2/done"; }
        if [ "$P2" != "$RUN" ]; then
            echo "== 2/4 phase 3 → $RUN ($PHASE3_CONFIG on $DATA/train to step $STEPS)"
            [ -f "$RUN/checkpoint.pt" ] || cp "$P2/checkpoint.pt" "$RUN/checkpoint.pt"
            nice -n 10 "${CLI[@]}" train --config "export/crownsmith_train/configs/$PHASE3_CONFIG" --data "$DATA/train" \
                --out "$RUN" --resume --max-minutes "$MINUTES" --stop-step "$STEPS"
            rm -f "$RUN/best.pt"  # its validation split is new data: the last state is the model
        fi
    fi
    CKPT="$RUN/best.pt"
    [ -f "$CKPT" ] || CKPT="$RUN/checkpoint.pt"
    echo "== 3/4 evaluate $CKPT on $EVAL_DATA (model vs template baseline)"
    nice -n 10 "${CLI[@]}" evaluate --model "$CKPT" --data "$EVAL_DATA" --train-data "$DATA/train" \
        --out "$RUN/eval_heldout.json"
    # per tooth group on the real held-out set, model vs the SSM-mean template
    nice -n 10 "${CLI[@]}" heldout-eval --model "$CKPT" --data "$DATA/heldout-real" --out "$RUN/eval_heldout_real.json"
    echo "== 4/4 export → $OUT (contract crown-completion-v2)"
    nice -n 10 "${CLI[@]}" export --checkpoint "$CKPT" --out "$OUT" --eval-data "$EVAL_DATA" \
        --train-data "$DATA/train" --version "$VERSION"
    # the real held-out results and issue 7's targets into the manifest; the finished crowns'
    # figures join with --pipeline-report (crownsmith eval --cases $DATA/heldout-real --json FILE)
    "${CLI[@]}" record-heldout --manifest "$OUT/manifest.json" --python-report "$RUN/eval_heldout_real.json"
    exit 0
fi

# ---- model 1.x: models/default 1.1.0 -----------------------------------------------------------
DATA="${DATA:-$ROOT/generated/default-ssm}"
RUN="${RUN:-$ROOT/export/runs/default}"
OUT="${OUT:-$ROOT/models/default}"
N_TRAIN="${N_TRAIN:-300}"
N_TEST="${N_TEST:-40}"
SHAPE_SOURCE=ssm   # model 1.x: crowns rebuilt from the SSM points

echo "== 1/4 data: $N_TRAIN training + $N_TEST held-out cases ($SHAPE_SOURCE crowns) + the real held-out set under $DATA"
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
[ -f "$DATA/heldout/index.json" ] || nice -n 10 "${CLI[@]}" generate-data --source ssm --shape-source "$SHAPE_SOURCE" \
    --n "$N_TEST" --seed 900000 --fdi all --crop-mm 16 --out "$DATA/heldout" --quiet
# The real held-out set: reference dentition 1 (never in training), one case per tooth, ~40 s.
[ -f "$DATA/heldout-real/index.json" ] || nice -n 10 "${CLI[@]}" heldout-data --out "$DATA/heldout-real" --crop-mm 16 --version 1 --quiet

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
