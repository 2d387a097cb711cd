#!/usr/bin/env bash
# Copies the small files of the Point cells run by run_point_cpu.sh from runs/ into
# experiments/results/<sweep>/ and writes the tables and figures there.
set -uo pipefail
cd "$(dirname "$0")/../.."
S=.venv/bin/sgawp
P=PointGoal2,PointButton2,PointPush2
for spec in main:$P ablation_exploration:PointPush2 ablation_combinations:$P; do
  name=${spec%%:*}; envs=${spec#*:}
  $S sweep "experiments/$name.toml" --envs "$envs" --export "experiments/results/$name"
  $S table "experiments/results/$name" > /dev/null
  $S plot "experiments/results/$name" > /dev/null
done
