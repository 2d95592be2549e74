#!/usr/bin/env bash
# The shipped models' training manifest: every command, in order, exactly as run.
#
#   bash scripts/train_shipped.sh RUNS_DIR        (resumable: rerun the same line after a kill)
#
# Two lanes run side by side, one CPU thread each (on 2 cores this beats one job on 2 threads):
#   lane A: the diffusion prior (PRIOR_THREADS threads: 2 once lane B is done, see below);
#   lane B: the CE style encoder, the FGD autoencoder, the human and robot SRA judges;
# then the joint refinement (prior frozen) and the choice of g_s on the validation people.
# The run of the shipped models: lane B finished after 25 min, then lane A was restarted (exact resume
# from its last checkpoint) with PRIOR_THREADS=2.  The shipped prior is the run's raw weights at step
# 4500 (snapshots/raw/step_0004500), not its EMA copy (the run's model.safetensors): on the validation
# people the EMA weights moved half as much at the same validation loss (RUNS/manifest.log), so refinement used the raw weights
# (what a run without EMA trains: SHIPPED_RECIPE in cospeech.pipeline.settings).
# Refinement ran 700 steps, then was resumed (exact) to 1,000 and beyond (session 8). On the validation
# people (g_a 3, g_s 3, 2 seeds) SRA peaked at step 1,000 (69 %, against 57 % at 750, 43 % at 1,250 and
# 47 % at 1,500), so the shipped run is the step-1,000 snapshot: REFINE_STEPS=1000 reproduces it.  The
# audio guidance g_a is chosen with g_s on the validation people, at human-scale motion
# (--scale-tolerance).  Step counts come from the environment (defaults below); each run keeps
# snapshots for the learning curves (`python bench/learning_curves.py RUNS_DIR`).  Every command line
# and its wall time is appended to RUNS_DIR/manifest.log.
set -euo pipefail
RUNS=${1:?usage: train_shipped.sh RUNS_DIR}
CS=${COSPEECH:-.venv/bin/cospeech}
PRIOR_STEPS=${PRIOR_STEPS:-4500}
PRIOR_THREADS=${PRIOR_THREADS:-1}
ENCODER_EPOCHS=${ENCODER_EPOCHS:-20}
REFINE_STEPS=${REFINE_STEPS:-1000}
FGD_EPOCHS=${FGD_EPOCHS:-10}
JUDGE_EPOCHS=${JUDGE_EPOCHS:-20}
WORLD_SEED=${WORLD_SEED:-0}
mkdir -p "$RUNS"
LOG="$RUNS/manifest.log"

run() {  # run NAME CMD...: skip when RUNS/.done/NAME exists, else run with --resume and stamp it
  local name=$1; shift
  if [ -f "$RUNS/.done/$name" ]; then echo "[skip] $name" >>"$LOG"; return 0; fi
  local t0; t0=$(date +%s)
  echo "[start $(date -u +%FT%TZ)] $name: $*" >>"$LOG"
  "$@" >"$RUNS/$name.log" 2>&1
  mkdir -p "$RUNS/.done"; touch "$RUNS/.done/$name"
  echo "[done  $(date -u +%FT%TZ)] $name: $(( $(date +%s) - t0 )) s" >>"$LOG"
}

export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
run world "$CS" world make --out "$RUNS/world" --preset demo --seed "$WORLD_SEED"
W="$RUNS/world"
COMMON=(--checkpoint-every 250 --resume --quiet)

(
  export OMP_NUM_THREADS=$PRIOR_THREADS MKL_NUM_THREADS=$PRIOR_THREADS
  run prior "$CS" train prior --data "$W" --out "$RUNS/prior" --epochs 100000 --max-steps "$PRIOR_STEPS" \
      --set train.ema=0.999 --snapshot-every 500 "${COMMON[@]}"
) &
lane_a=$!
(
  run encoder "$CS" train encoder --data "$W" --out "$RUNS/encoder" --epochs "$ENCODER_EPOCHS" "${COMMON[@]}"
  run fgd "$CS" train fgd --data "$W" --out "$RUNS/fgd" --epochs "$FGD_EPOCHS" "${COMMON[@]}"
  run judge "$CS" train judge --data "$W" --out "$RUNS/judge" --space human --epochs "$JUDGE_EPOCHS" \
      --set train.seed=1001 "${COMMON[@]}"
  run judge_robot "$CS" train judge --data "$W" --out "$RUNS/judge_robot" --space robot --epochs "$JUDGE_EPOCHS" \
      --set train.seed=1001 "${COMMON[@]}"
) &
lane_b=$!
wait $lane_a; wait $lane_b

export OMP_NUM_THREADS=2 MKL_NUM_THREADS=2
# the prior's raw weights at its last step: the run keeps an EMA (its model.safetensors holds the EMA copy)
PRIOR_RAW="$RUNS/prior/snapshots/raw/step_$(printf %07d "$PRIOR_STEPS").safetensors"
run refined "$CS" train refine --prior "$PRIOR_RAW" --encoder "$RUNS/encoder" --data "$W" --out "$RUNS/refined" \
    --epochs 100000 --max-steps "$REFINE_STEPS" --snapshot-every 250 "${COMMON[@]}"
run model "$CS" tune-guidance --model "$RUNS/refined" --data "$W" --fgd "$RUNS/fgd" --judge "$RUNS/judge" \
    --robot-judge "$RUNS/judge_robot" --out "$RUNS/model" --grid 1,2,3,4,5,6,7 --g-a-grid 2,2.5,3,3.5,4 \
    --scale-tolerance 0.25 --seeds 2 --quiet
echo "[all done $(date -u +%FT%TZ)]" >>"$LOG"
