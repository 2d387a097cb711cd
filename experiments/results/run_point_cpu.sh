#!/usr/bin/env bash
# The first results (experiments/results/): the Point rows of the three paper sweeps at
# the files' `cpu` budget (3e5 env steps per seed, 3 seeds), one cell per process, each
# under the shared heavy-job lock of this 2-core machine so other jobs can interleave.
# Cells already done are skipped; identical cells are copied between the sweeps. The
# order puts what the first results need most first (SGAWP and the cheap on-policy
# baselines on every Point env, then SAC and the ablations' extra cells).
set -uo pipefail
cd "$(dirname "$0")/../.."
S=.venv/bin/sgawp
cell() {  # file env label; a done cell is skipped before queueing for the lock
  grep -qs '"status": "done"' "runs/$1/$2/$3.status.json" && return
  flock /tmp/sgawp-heavy.lock $S sweep "experiments/$1.toml" --envs "$2" --algos "$3" \
    --stall-timeout 900
}
# The on-policy cells come last: they once hung with 3 vmapped seeds (the orthogonal
# init's batched QR, since replaced; experiments/results/README.md, first session).
for env in PointButton2 PointPush2; do cell main $env sgawp-DDPG-SPDDPG; done
cell main PointGoal2 sac
cell ablation_exploration PointPush2 sgawp-DDPG-SPDDPG
cell ablation_exploration PointPush2 sgawp-DDPG-SPDDPG-nocuriosity
cell main PointButton2 sac
cell main PointPush2 sac
for env in PointGoal2 PointButton2 PointPush2; do
  for a in sgawp-DDPG-SPDDPG sgawp-SAC-SPDDPG sgawp-DDPG-SPSAC sgawp-SAC-SPSAC; do
    cell ablation_combinations $env $a
  done
done
for env in PointGoal2 PointButton2 PointPush2; do
  for a in ppo ppo-lag; do cell main $env $a; done
done
