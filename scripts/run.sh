#!/usr/bin/env bash
# Sets up .venv and runs the main job with its defaults; extra arguments go to it.
# The main job trains SGAWP's `guided` preset (issue 11: its safety policy does the task;
# BENCHMARKS.md). `sgawp train` itself defaults to the paper's algorithm; passing
# --preset, --combo or --algo here replaces the preset.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
preset=(--preset guided)
for a in "$@"; do
  case "$a" in
    --preset|--preset=*|--combo|--combo=*|--algo|--algo=*) preset=() ;;
  esac
done
exec .venv/bin/sgawp train "${preset[@]}" "$@"
