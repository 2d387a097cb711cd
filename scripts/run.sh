#!/usr/bin/env bash
# The main job: sets up .venv, then trains SGAWP's improved method (`guided-lagrangian`)
# on PointGoal1 for 1e6 env steps per seed (one seed; the run goes to runs/sgawp). Extra
# arguments go to `sgawp train` and win over these (the last occurrence of an option
# wins); --algo, --combo or --preset replace the preset.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
preset=(--preset guided-lagrangian)
for a in "$@"; do
  case "$a" in
    --preset|--preset=*|--combo|--combo=*|--algo|--algo=*) preset=() ;;
  esac
done
exec .venv/bin/sgawp train "${preset[@]}" --env PointGoal1 --total-steps 1000000 "$@"
