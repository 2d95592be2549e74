#!/usr/bin/env bash
# After scripts/train_shipped.sh: measure, ship and document the models (the commands as run).
#
#   bash scripts/finish_shipped.sh RUNS_DIR DEMO_ROOT
#
# learning curves and the samplers on the validation people, the models into the package, the
# shipped-model demo on the unseen people of worlds 0, 1 and 2, then docs/MODEL_CARD.md.
set -euo pipefail
RUNS=${1:?usage: finish_shipped.sh RUNS_DIR DEMO_ROOT}
DEMO=${2:?usage: finish_shipped.sh RUNS_DIR DEMO_ROOT}
CS=${COSPEECH:-.venv/bin/cospeech}
PY=${PYTHON:-.venv/bin/python}
mkdir -p docs/shipped docs/figures "$DEMO"
LOG="$RUNS/manifest.log"
step() { echo "[start $(date -u +%FT%TZ)] $*" >>"$LOG"; local t0; t0=$(date +%s); "$@"; echo "[done  $(date -u +%FT%TZ)] $(( $(date +%s) - t0 )) s" >>"$LOG"; }

step "$PY" scripts/ship_models.py "$RUNS"
"$CS" data info "$RUNS/world" --json > docs/shipped/world.json
# the temporal smoothing sigma on the validation people of the three tuning worlds (then set
# cospeech.config.DEFAULT_SMOOTH to it)
step "$PY" scripts/choose_smoothing.py "$RUNS/world" "$RUNS/world1" "$RUNS/world2" docs/shipped/smoothing.json
# the shipped-model demo on a fresh world, timed (the <= 6 min goal), then two other worlds side by side
step "$CS" demo --seed 0 --out "$DEMO/seed0" --quiet > "$DEMO/seed0.json"
( OMP_NUM_THREADS=1 "$CS" demo --seed 1 --out "$DEMO/seed1" --quiet > "$DEMO/seed1.json" ) &
( OMP_NUM_THREADS=1 "$CS" demo --seed 2 --out "$DEMO/seed2" --quiet > "$DEMO/seed2.json" ) &
wait
for s in 0 1 2; do mkdir -p "docs/shipped/eval_seed$s"; cp "$DEMO/seed$s/metrics.json" "docs/shipped/eval_seed$s/"; done
GS=$("$PY" -c "from cospeech import checkpoint; print(checkpoint.read_info(\"$RUNS/model\").config.diffusion.g_s)")
GA=$("$PY" -c "from cospeech import checkpoint; print(checkpoint.read_info(\"$RUNS/model\").config.diffusion.g_a)")
# every snapshot scored at the shipped operating point (the tuned g_a; refinement also at the tuned g_s)
step "$PY" bench/learning_curves.py "$RUNS" --out docs/shipped --gs "$GS" --ga "$GA"
step "$CS" bench --sizes tiny --samplers ddpm,ddim,dpm_solver_pp_sde --steps 10,15,20 --quality-etas 1 \
    --quality-seeds 2 --recipes none --repeats 5 --model "$RUNS" --data "$RUNS/world" --json docs/shipped/quality.json --quiet
"$PY" scripts/model_card.py
# the README's picture: a frame of seed 0's real / ours / wrong / prior grid, 4 s in
"$PY" - "$DEMO/seed0" <<'PYEOF'
import glob, subprocess, sys
import imageio_ffmpeg
grid = sorted(glob.glob(f"{sys.argv[1]}/videos/*_grid.mp4"))[0]
subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-ss", "4", "-i", grid,
                "-frames:v", "1", "docs/figures/grid.png"], check=True)
PYEOF
