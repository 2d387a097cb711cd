"""How long a sweep cell takes on the 2-core CPU, for `sgawp sweep --dry-run`.

Rates per algorithm family, fitted to the committed cells' wall times; a guide to plan a
grid with, not a promise (a measured cell's own `timing.json` is the figure to quote).
"""

from __future__ import annotations

from sgawp_jax.sweeps.spec import Cell

RATES = {"sgawp": 1500.0, "sac": 2500.0, "ddpg": 2200.0, "ppo": 6000.0, "trpo": 6200.0}
"""Env-steps/s of 3 seeds on the 2-core CPU per family; the off-policy ones at 2 updates
per 32 env steps (SAC: the `main` Point cells, 3 seeds x 3e5 in 369-417 s); a config with
more updates per env step pays `UPDATE_S` per extra update.
The on-policy ones are whole runs' chunk rates, not a short benchmark's (the updates take
about half of a 16,000-step iteration): PPO-Lag 5,500 on PointGoal1 at 1e7 and
5,600-8,200 on the held-out Point cells; TRPO-Lag, CPO and TRPO-PID 5,600-6,400 on
PointGoal1 at 1e7 (quiet) and 6,300-10,400 on the held-out Point cells."""
ROBOT_FACTOR = {"Point": 1.0, "Car": 0.5, "Doggo": 0.5}
"""Rate of each robot relative to Point for the on-policy families, whose env step is
about half of an iteration: the `main` cells (3 seeds x 304,000) took 2.3-3.9 min on the
Point level-2 envs, 5.3-8.4 on the Car ones, 4.6 (DoggoGoal2) and 6.6 (DoggoButton2) min
for PPO-Lag on the Doggo ones."""
SGAWP_ROBOT_FACTOR = {"Point": 1.0, "Car": 0.95, "Doggo": 0.95}
"""The same for SGAWP, which its two learners bound on a CPU: held-out
`guided-lagrangian`, CarGoal2 1,476 s against PointPush2 1,433 s; `paper` on DoggoGoal2,
3 seeds, 1,760-1,805 env-steps/s against ~1,700 on Point."""
OFF_POLICY_ENV_S = {"Point": 0.0, "Car": 3.3e-4, "Doggo": 3.2e-4}
"""Seconds per env step (summed over 3 seeds) that Car and Doggo add to Point's for SAC
and DDPG, whatever their update count: the `main` SAC cells (3 seeds x 3e5, 2 updates per
32 env steps) took 369-417 s on the Point level-2 envs, 622-753 s on the Car ones and
688 s on DoggoGoal2. DDPG is not timed on Car or Doggo; it is taken to add the same."""
RATED_UPDATES_PER_STEP = 2 / 32
"""Updates per env step at which `RATES` were measured for the off-policy baselines."""
UPDATE_S = (4553.0 / 900_000 - 1 / RATES["sac"]) / (1 - RATED_UPDATES_PER_STEP)
"""Seconds (3 seeds summed) that each further update per env step adds to an off-policy
baseline: a line through SAC's rate at 2 updates per 32 env steps and `main`'s PointGoal2
SAC-Lag cell at one per env step (OmniSafe's recipe, 3 seeds x 3e5, chunks 4,553 s,
~5.0e-3 s per env step)."""
FAMILY = {"td3": "ddpg", "cpo": "trpo", "pcpo": "trpo", "focops": "ppo", "cup": "ppo"}
"""Algorithms timed like another family's (same rollout and update shapes)."""
COMPILE_S = {"sgawp": 60.0, "sac": 40.0, "ddpg": 40.0, "ppo": 30.0, "trpo": 40.0}


def estimate_s(cell: Cell) -> float:
  """Estimated wall seconds of a cell on the 2-core CPU (rates above; a guide, not a
  promise)."""
  base = cell.algo.name.split("-")[0]
  fam = FAMILY.get(base, base)
  robot = next((r for r in ROBOT_FACTOR if cell.env.startswith(r)), "Point")
  baseline_off_policy = fam in ("sac", "ddpg")
  factor = 1.0 if baseline_off_policy else (
      SGAWP_ROBOT_FACTOR if fam == "sgawp" else ROBOT_FACTOR)[robot]
  seeds_factor = min(1.0, cell.run.seeds / 3) ** 0.3  # fewer vmapped seeds, lower rate
  per_step_s = 1.0 / (RATES.get(fam, 1500.0) * factor * seeds_factor)
  cfg = cell.config
  if baseline_off_policy:
    per_step_s += OFF_POLICY_ENV_S[robot]
    if hasattr(cfg, "updates_per_iter"):
      extra = cfg.updates_per_iter / cfg.num_envs - RATED_UPDATES_PER_STEP
      per_step_s += extra * UPDATE_S / seeds_factor
  return COMPILE_S.get(fam, 60.0) + cell.run.total_steps * cell.run.seeds * per_step_s
