#!/usr/bin/env bash
# The shipped models' training manifest: every command, in order, exactly as run.
#
#   bash scripts/train_shipped.sh RUNS_DIR        (resumable: rerun the same line after a kill)
#
# Two lanes run side by side, one CPU thread each (on 2 cores this beats one job on 2 threads):
#   lane A: the diffusion prior (PRIOR_THREADS threads: 2 once lane B is done, see below);
#   lane B: the CE style encoder, the val people of the worlds TUNE_WORLDS, then (EVALUATORS=train) the
#           FGD autoencoder and the human and robot SRA judges;
# then the joint refinement (prior frozen) and the choice of (g_a, g_s) on the validation people.
# The run of the shipped models (session 17): EVALUATORS=keep (the evaluators of the earlier shipped
# set); lane B finished after 5 min, then lane A was restarted (exact resume from its last checkpoint)
# with PRIOR_THREADS=2.  The shipped prior is the run's raw weights at its last step
# (snapshots/raw/step_<PRIOR_STEPS>), not its EMA copy (the run's model.safetensors): on the validation
# people the EMA weights moved less and followed the speech less at the same validation loss, so
# refinement uses the raw weights (what a run without EMA trains: SHIPPED_RECIPE in
# cospeech.pipeline.settings).  9,000 steps: on the validation people of worlds 0 and 1 the raw
# snapshots' speech-motion r rose to 0.4-0.9 x real's by then (0.24 x at the earlier 4,500).  The
# refinement keeps an EMA (decay 0.995) of its weights, which ships: its raw snapshots swung (SRA 54-72 %
# between steps 250 and 1,000) where the EMA ones did not.  The operating point is chosen on the val
# people of three worlds (seeds 0, 1, 2): seven people of one world did not show what style guidance
# costs the speech coupling (flat on world 0, halved on worlds 1 and 2 above g_s 3).  Step counts come
# from the environment (defaults below); each run keeps snapshots for the learning curves
# (`python bench/learning_curves.py RUNS_DIR`).  Every command line and its wall time is appended to
# RUNS_DIR/manifest.log.
set -euo pipefail
RUNS=${1:?usage: train_shipped.sh RUNS_DIR}
CS=${COSPEECH:-.venv/bin/cospeech}
PRIOR_STEPS=${PRIOR_STEPS:-9000}
PRIOR_THREADS=${PRIOR_THREADS:-1}
ENCODER_EPOCHS=${ENCODER_EPOCHS:-20}
REFINE_STEPS=${REFINE_STEPS:-1000}
FGD_EPOCHS=${FGD_EPOCHS:-10}
JUDGE_EPOCHS=${JUDGE_EPOCHS:-20}
WORLD_SEED=${WORLD_SEED:-0}
# worlds whose val people join the choice of (g_a, g_s): every world draws its people from one population
TUNE_WORLDS=${TUNE_WORLDS:-1 2}
# keep: the FGD autoencoder and the judges are the shipped ones (the evaluators are not part of the retrain)
EVALUATORS=${EVALUATORS:-train}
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
      --set train.ema=0.999 --snapshot-every 500 --checkpoint-every 50 --resume --quiet
) &
lane_a=$!
(
  run encoder "$CS" train encoder --data "$W" --out "$RUNS/encoder" --epochs "$ENCODER_EPOCHS" "${COMMON[@]}"
  for seed in $TUNE_WORLDS; do
    run "world$seed" "$CS" world make --out "$RUNS/world$seed" --preset demo --seed "$seed"
  done
  [ "$EVALUATORS" = keep ] && exit 0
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
# the refinement keeps an EMA of its weights (decay 0.995): its raw snapshots swing from one to the next
run refined "$CS" train refine --prior "$PRIOR_RAW" --encoder "$RUNS/encoder" --data "$W" --out "$RUNS/refined" \
    --epochs 100000 --max-steps "$REFINE_STEPS" --snapshot-every 250 --set train.ema=0.995 "${COMMON[@]}"
if [ "$EVALUATORS" = keep ]; then EV=(--fgd fgd --judge judge --robot-judge judge_robot)
else EV=(--fgd "$RUNS/fgd" --judge "$RUNS/judge" --robot-judge "$RUNS/judge_robot"); fi
ALSO=(); for seed in $TUNE_WORLDS; do ALSO+=(--also-data "$RUNS/world$seed"); done
# --jitter-ceiling 2 (issue #18's own jitter bar) joined the rule in session 24, under matched smoothing: the
# shipped models' run chose g_a 3, g_s 3 with it, as it had without it (the shipped run was tuned in session 18)
run model "$CS" tune-guidance --model "$RUNS/refined" --data "$W" "${ALSO[@]}" "${EV[@]}" --out "$RUNS/model" \
    --grid 2,3,4,5,6 --g-a-grid 2.5,3,3.5 --scale-tolerance 0.25 --coupling-floor 0.7 --jitter-ceiling 2 \
    --seeds 2 --max-eval-seconds 12 --quiet
echo "[all done $(date -u +%FT%TZ)]" >>"$LOG"
