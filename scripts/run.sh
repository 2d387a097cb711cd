#!/usr/bin/env bash
# Sets up .venv and runs the main job with its defaults; extra arguments go to it.
# The main job trains SGAWP's `guided-ar10-utd16-gate-slowlam` preset on PointGoal1 for
# 1e6 env steps (issue 11's goal setting: its safety policy does the task inside the cost limit;
# BENCHMARKS.md). `sgawp train` itself defaults to the paper's algorithm on PointGoal2;
# passing --preset, --combo or --algo here replaces the preset, --env and --total-steps
# the env and budget (the last occurrence of an option wins).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
preset=(--preset guided-ar10-utd16-gate-slowlam)
for a in "$@"; do
  case "$a" in
    --preset|--preset=*|--combo|--combo=*|--algo|--algo=*) preset=() ;;
  esac
done
exec .venv/bin/sgawp train "${preset[@]}" --env PointGoal1 --total-steps 1000000 "$@"
