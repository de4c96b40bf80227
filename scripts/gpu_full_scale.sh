#!/usr/bin/env bash
# The LM-O recipe (experiment=lmo_cpu) at full scale on one CUDA GPU, inside a fixed wall-clock budget:
# 256-px zoom-in crops, output stride 8, PVNet's stage-1 widths and the HVNet paper's confidence net,
# a bigger batch, more renders and fusions, then `hvnet eval` of best.pt on the held-out real images
# (whole frames through the localiser, and crop=gt: the ground-truth boxes), and a docs/RESULTS.md-style
# markdown block (commands, times, machine: nvidia-smi's GPU name, lscpu's CPU model) in $OUT/RESULTS_block.md.
#
#   bash scripts/gpu_full_scale.sh                      # driller (obj 8), ../shared/data/lmo, 10 minutes in all
#   OBJ_ID=6 TOTAL_MIN=30 bash scripts/gpu_full_scale.sh
#   PROTOCOL=standard LM_ROOT=/data/lm TOTAL_MIN=60 bash scripts/gpu_full_scale.sh   # train on LINEMOD, test on LM-O
#
# Protocols (README "Protocols"): PROTOCOL=same_scene (the default) trains on LM-O's own frames and evaluates on its
# test frames (data.val.test_every: neither trained on nor used to pick best.pt); PROTOCOL=standard trains on a LINEMOD BOP split (LM_ROOT/LM_SPLIT, e.g. BOP's
# lm train_pbr: physically based renders; the object ids and meshes are LM-O's; LM's real frames of scene 2 are
# LM-O's, so LM_SPLIT=test would need data.scenes without 2) and evaluates on every LM-O
# BOP19 target of the object (LMO_ROOT/test_targets_bop19.json; bop19/*.csv for bop_toolkit), as PVNet's and
# the BOP challenge's LM-O figures do.
#
# Steps, each timed: (1) the training data (with RENDERS > 0 the renders, made into $OUT/renders by composing the
# very config `hvnet train` gets, so the training run finds them cached); (2) `hvnet train` with trainer.time_budget_min = what is left of
# TOTAL_MIN after the renders and EVAL_MIN; (3) the two evaluations; (4) the block.
# Environment (defaults): LMO_ROOT (../shared/data/lmo), OBJ_ID (8), OUT (runs/gpu_full_scale_obj$OBJ_ID),
# TOTAL_MIN (10), EVAL_MIN (1.5: kept for step 3), RENDERS (0: the recipe's default, real images + fusions,
# docs/RESULTS.md §0a-3; N > 0 adds N renders), FUSIONS (10000), EPOCHS (30; lmo_cpu's
# sched=budget_cosine anneals to the end of the epochs or the time budget, whichever comes first), BATCH (32),
# WORKERS (12), SEED (0), PROTOCOL (same_scene | standard), LM_ROOT (../shared/data/lm), LM_SPLIT (train_pbr).
# Exits 2 with a message when there is no CUDA device (it does not fall back to the CPU).
set -euo pipefail
cd "$(dirname "$0")/.."

LMO_ROOT=${LMO_ROOT:-../shared/data/lmo}
OBJ_ID=${OBJ_ID:-8}
OUT=${OUT:-runs/gpu_full_scale_obj${OBJ_ID}}
TOTAL_MIN=${TOTAL_MIN:-10}
EVAL_MIN=${EVAL_MIN:-1.5}
RENDERS=${RENDERS:-0}
FUSIONS=${FUSIONS:-10000}
EPOCHS=${EPOCHS:-30}
BATCH=${BATCH:-32}
WORKERS=${WORKERS:-12}
SEED=${SEED:-0}
PROTOCOL=${PROTOCOL:-same_scene}
LM_ROOT=${LM_ROOT:-../shared/data/lm}
LM_SPLIT=${LM_SPLIT:-train_pbr}

die() { echo "gpu_full_scale.sh: $*" >&2; exit 2; }

command -v nvidia-smi >/dev/null 2>&1 || die "no nvidia-smi: this script needs a CUDA GPU (it does not run on the CPU)"
python -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)' \
  || die "torch.cuda.is_available() is False (torch $(python -c 'import torch; print(torch.__version__)')): this script needs a CUDA GPU"
[ -d "$LMO_ROOT/test" ] || die "LMO_ROOT=$LMO_ROOT: no BOP test split there (the real LM-O files)"
case "$PROTOCOL" in
  same_scene) TRAIN_ROOT=$LMO_ROOT; TRAIN_SPLIT=test; TEST_HOLD_OUT=() ;;
  standard)
    [ -d "$LM_ROOT/$LM_SPLIT" ] || die "PROTOCOL=standard: LM_ROOT=$LM_ROOT has no $LM_SPLIT split (BOP's lm dataset: lm_train_pbr.zip)"
    [ -f "$LMO_ROOT/test_targets_bop19.json" ] || die "PROTOCOL=standard: no $LMO_ROOT/test_targets_bop19.json (BOP's lmo test targets)"
    TRAIN_ROOT=$LM_ROOT; TRAIN_SPLIT=$LM_SPLIT; TEST_HOLD_OUT=(data.val.test_every=null) ;;
  *) die "PROTOCOL=$PROTOCOL: expected same_scene or standard" ;;
esac
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
T_START=$(date +%s)

GPU_NAME=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -n 1)
CPU_NAME=$(lscpu | sed -n 's/^Model name:[[:space:]]*//p' | head -n 1)
NCPU=$(nproc)

# The full-scale overrides of experiment=lmo_cpu (one list: the renders step and `hvnet train` get the same).
OVERRIDES=(
  experiment=lmo_cpu
  "data.root='$TRAIN_ROOT'" "data.split=$TRAIN_SPLIT" "data.obj_id=$OBJ_ID" "seed=$SEED"
  data.zoom.size=256
  model.backbone.output_stride=8
  model.stage1.fc_dim=256 'model.stage1.decoder_channels=[128,64,32,32]'
  'model.confidence.channels=[32,64,128,256]'
  "data.batch_size=$BATCH" "data.num_workers=$WORKERS"
  "data.extra.1.num_samples=$FUSIONS"
  trainer.device=cuda trainer.threads=null "trainer.epochs=$EPOCHS" trainer.limit_train_batches=100
  trainer.progress=false
  "${TEST_HOLD_OUT[@]}"  # standard: the test frames are another dataset's, every training image trains
)
if [ "$RENDERS" -gt 0 ]; then  # the recipe ships its renders switched off (configs/experiment/lmo_cpu.yaml)
  OVERRIDES+=(data.extra.0.enabled=true "data.extra.0.num_images=$RENDERS" "data.extra.0.workers=$WORKERS" data.extra.0.progress=false)
fi

echo "== 1/4 training data ($RENDERS renders into $OUT/renders, $NCPU CPU cores)"
T0=$(date +%s)
python - "$OUT" "${OVERRIDES[@]}" <<'EOF'
import sys

from hvnet.apps.data import build_training_data
from hvnet.common.config import load_config, override_value

out, overrides = sys.argv[1], sys.argv[2:]
cfg = load_config("train", [*overrides, f"out_dir={override_value(out)}"])
data = build_training_data(cfg.data, seed=int(cfg.seed))
print(f"training data ready: {data.split['extra_train_sources']}")
EOF
T_RENDER=$(( $(date +%s) - T0 ))

ELAPSED_S=$(( $(date +%s) - T_START ))
# what is left of TOTAL_MIN after the renders, EVAL_MIN and half a minute for start-up and the final validation
BUDGET_MIN=$(python -c "print(max(1.0, round($TOTAL_MIN - $ELAPSED_S / 60.0 - $EVAL_MIN - 0.5, 1)))")
echo "== 2/4 hvnet train: trainer.time_budget_min=$BUDGET_MIN (renders took ${T_RENDER} s)"
T0=$(date +%s)
TRAIN_CMD=(hvnet train "${OVERRIDES[@]}" "trainer.time_budget_min=$BUDGET_MIN" "hydra.run.dir='$OUT'")
"${TRAIN_CMD[@]}"
T_TRAIN=$(( $(date +%s) - T0 ))
CKPT="$OUT/checkpoints/best.pt"
[ -f "$CKPT" ] || die "training wrote no $CKPT"

EVAL_COMMON=("ckpt='$CKPT'" "data.root='$LMO_ROOT'" data.split=test "data.obj_id=$OBJ_ID" device=cuda progress=false)
if [ "$PROTOCOL" = standard ]; then  # every LM-O BOP19 target of the object (none of them trained on)
  EVAL_COMMON+=("data.split_file='$LMO_ROOT/test_targets_bop19.json'")
  EVAL_WHAT="LM-O's BOP19 targets"
else  # the LM-O test frames (data.val.test_every): neither trained on nor used to pick best.pt
  TEST_IDS=$(python -c "import json, sys; print(json.dumps(json.load(open(sys.argv[1]))['test_images']).replace(' ', ''))" "$OUT/split.json")
  EVAL_COMMON+=("data.image_ids=$TEST_IDS")
  EVAL_WHAT="the held-out real test frames"
fi
echo "== 3/4 hvnet eval on $EVAL_WHAT: whole frames (localiser), then crop=gt"
T0=$(date +%s)
hvnet eval "${EVAL_COMMON[@]}" crop=auto "hydra.run.dir='$OUT/eval_frames'"
T_EVAL_FRAMES=$(( $(date +%s) - T0 ))
T0=$(date +%s)
hvnet eval "${EVAL_COMMON[@]}" crop=gt "hydra.run.dir='$OUT/eval_crop_gt'"
T_EVAL_GT=$(( $(date +%s) - T0 ))

echo "== 4/4 $OUT/RESULTS_block.md"
python - "$OUT" "$OBJ_ID" "$PROTOCOL" "$GPU_NAME" "$CPU_NAME" "$NCPU" "$T_RENDER" "$T_TRAIN" "$T_EVAL_FRAMES" "$T_EVAL_GT" "$BUDGET_MIN" \
  "${TRAIN_CMD[*]}" "hvnet eval ${EVAL_COMMON[*]}" <<'EOF'
import datetime
import json
import sys
from pathlib import Path

import torch

out, obj_id, protocol, gpu, cpu, ncpu, t_render, t_train, t_frames, t_gt, budget, train_cmd, eval_cmd = sys.argv[1:]
out = Path(out)
train = json.loads((out / "metrics.json").read_text())
KEYS = ("add_s_recall", "proj2d_recall", "rot_err_deg_median", "trans_err_mm_median", "kp_err_px_mean", "num_images")


def cell(v):
    return "–" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))


rows = []
for name in ("eval_frames", "eval_crop_gt"):
    metrics = json.loads((out / name / "metrics.json").read_text())
    for method, m in metrics.items():
        label = m.get("crop_label", m.get("crop", "whole frames"))
        rows.append(f"| {method} | {label} | " + " | ".join(cell(m.get(k)) for k in KEYS) + " |")
lines = [
    f"### LM-O obj {obj_id}: experiment=lmo_cpu at full scale on one GPU, protocol {protocol} ({datetime.date.today()})",
    "",
    f"**Machine:** {gpu} (nvidia-smi), {cpu} × {ncpu} cores (lscpu), torch {torch.__version__}, CUDA {torch.version.cuda}.",
    f"**Time:** training data (renders when RENDERS > 0) {t_render} s, training {t_train} s (trainer.time_budget_min={budget}), "
    f"evaluation {t_frames} s + {t_gt} s.",
    "",
    "```bash",
    "bash scripts/gpu_full_scale.sh   # ran:",
    train_cmd,
    eval_cmd + " crop=auto",
    eval_cmd + " crop=gt",
    "```",
    "",
    f"Training: {cell(train.get('epochs'))} epochs, {cell(train.get('steps'))} steps; "
    f"best: {json.dumps(train.get('best'))}.",
    "",
    "| method | boxes | " + " | ".join(KEYS) + " |",
    "|" + "---|" * (len(KEYS) + 2),
    *rows,
    "",
]
(out / "RESULTS_block.md").write_text("\n".join(lines))
print("\n".join(lines))
EOF
echo "gpu_full_scale.sh: done in $(( $(date +%s) - T_START )) s; $OUT/RESULTS_block.md"
