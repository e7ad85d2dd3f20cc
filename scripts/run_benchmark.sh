#!/usr/bin/env bash
# The reference-policy benchmark (results/benchmark/): every policy on every scenario, on the held-out
# episodes (seeds 10000-10199, disjoint from every training seed), one JSON per cell. A cell whose JSON
# exists is skipped, so an interrupted run resumes where it stopped.
#
#   scripts/run_benchmark.sh [POLICY ...]          (default: zero random lane_keeper lattice)
#   EPISODES=200 SEED=10000 OUT=results/benchmark scripts/run_benchmark.sh lattice
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${EPISODES:-200}
seed=${SEED:-10000}
out=${OUT:-results/benchmark}
mkdir -p "$out"
policies=("$@")
[ ${#policies[@]} -gt 0 ] || policies=(zero random lane_keeper lattice)
for policy in "${policies[@]}"; do
  for env in irp-obstacles-v0 irp-traffic-v0 irp-lane-change-v0 irp-overtake-v0; do
    json="$out/${policy}_${env}.json"
    [ -f "$json" ] && continue
    echo "$policy $env"
    python -m sb3_irp.evaluate --policy "$policy" --env "$env" -n "$episodes" --seed "$seed" -o "$json" --no-progress
  done
done
python scripts/benchmark_table.py "$out"
