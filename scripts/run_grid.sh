#!/usr/bin/env bash
# Train a set of methods on one scenario with one budget and seed, one after the other, recording
# the commit and command of every run next to its logs. Long: run it in the background.
#   scripts/run_grid.sh <env-id> <n-timesteps> <seed> <log-folder> <algo>...
set -euo pipefail
env_id=$1; n=$2; seed=$3; folder=$4; shift 4
mkdir -p "$folder"
for algo in "$@"; do
  cmd=(python -m sb3_irp.train --algo "$algo" --env "$env_id" -n "$n" --seed "$seed" -f "$folder"
       --eval-freq 5000 --eval-episodes 10 --save-freq 10000)
  printf '%s\t%s\t%s\t%s\n' "$(date -u +%FT%TZ)" "$(git rev-parse --short HEAD)" "$seed" "${cmd[*]}" >> "$folder/commands.tsv"
  "${cmd[@]}" > "$folder/${algo}_${env_id}_${seed}.log" 2>&1 || echo "run failed: $algo $env_id (see log)" >&2
done
