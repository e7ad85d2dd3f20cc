#!/usr/bin/env bash
# One validation run of the method study: train with the zoo command, then evaluate the final model on
# the validation episodes (seeds 20000...), recording the command, seed, commit, budget and wall time.
#   scripts/validation_run.sh <study> <label> <algo> <env-id> <seed> <n-timesteps> [sb3_irp.train args...]
# Writes results/validation/<study>/<label>/<env-id>/seed<seed>.json (the evaluation JSON) and appends to
# results/validation/<study>/runs.tsv. Training logs (model, TensorBoard) go to logs/validation/<study>/<label>
# (not committed). VALIDATION_EPISODES (default 30) sets the number of evaluation episodes.
set -euo pipefail
study=$1; label=$2; algo=$3; env_id=$4; seed=$5; n=$6; shift 6
case $seed in 100|101|102|103|104) ;; *) echo "validation seeds are 100-104, got $seed" >&2; exit 2;; esac
episodes=${VALIDATION_EPISODES:-30}
logs="logs/validation/$study/$label"
out="results/validation/$study/$label/$env_id"
mkdir -p "$logs" "$out"
export OMP_NUM_THREADS=1
cmd=(python -m sb3_irp.train --algo "$algo" --env "$env_id" -n "$n" --seed "$seed" -f "$logs" --verbose 0 "$@")
commit=$(git rev-parse --short HEAD)
start=$(date +%s)
"${cmd[@]}" > "$logs/${env_id}_seed$seed.log" 2>&1
trained=$(( $(date +%s) - start ))
# the run folder this training wrote (rl_zoo3 prints it); not the newest folder, which may be a parallel run's
run=$(sed -n 's/^Log path: //p' "$logs/${env_id}_seed$seed.log" | tail -1)
[ -f "$run/$env_id.zip" ] || { echo "no model $run/$env_id.zip (see $logs/${env_id}_seed$seed.log)" >&2; exit 1; }
python -m sb3_irp.evaluate --model "$run/$env_id.zip" -n "$episodes" --seed 20000 --no-progress \
  -o "$out/seed$seed.json" > "$logs/${env_id}_seed${seed}_eval.log" 2>&1
printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$(date -u +%FT%TZ)" "$commit" "$label" "$env_id" \
  "$seed" "$n" "$trained" "${cmd[*]}" >> "results/validation/$study/runs.tsv"
tail -1 "$logs/${env_id}_seed${seed}_eval.log"
