"""The Python entry points a notebook needs: `train`, `load_run` and `evaluate`.

    from sgawp_jax import train, evaluate
    rows = train(env="PointGoal1", preset="guided-lagrangian", total_steps=1_000_000,
                 out="runs/pg1")
    evaluate("runs/pg1", episodes=100)["mean"]      # {"eval_reward": ..., "eval_cost": ...}

They do what `sgawp train` and `sgawp eval` do, with the same run directory.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from sgawp_jax.training.config import RunConfig, check_numbers


def train(env: str = "PointGoal2", *, algo: str = "sgawp", preset: str | None = None,
          combo: str | None = None, config: Any = None, overrides: dict[str, Any] | None = None,
          total_steps: int = 200_000, seeds: int = 1, seed: int = 0, out: str | None = None,
          resume: bool = False, resume_step: int | None = None, overwrite: bool = False,
          progress: bool = False, tensorboard: bool = True, **run: Any) -> list[dict[str, Any]]:
  """Trains `algo` on `env` and returns every metrics row (one dict per seed and row).

  Args:
    env: an `envs.names()` name (or a Safety-Gymnasium id).
    algo: a registry name (`sgawp`, `ppo-lag`, `sac-lag`, ...).
    preset, combo: SGAWP's named configs (`paper`, `guided-lagrangian`; `DDPG-SPDDPG`, ...).
    config: a whole config of the algorithm's class instead (then no preset or combo).
    overrides: dotted field overrides, e.g. `{"lagrange.cost_limit": 25.0}`.
    total_steps, seeds, seed, **run: `RunConfig` fields (`log_every`, `eval_episodes`, ...).
    out: run directory (None: nothing is written); `resume`, `resume_step`, `overwrite` as
      in the CLI.

  Raises:
    ValueError: a bad name or value (every number is checked); TrainingDiverged: a loss or
    parameter became non-finite (the checkpoints hold only states from before it).
  """
  from sgawp_jax.sweeps.spec import override  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import loop, registry  # pylint: disable=g-import-not-at-top
  if config is not None and (preset is not None or combo is not None):
    raise ValueError("give a config, or a preset / combo, not both")
  cfg = config if config is not None else registry.resolve(algo, combo=combo, preset=preset)
  if overrides:
    cfg = override(cfg, dict(overrides), "overrides")
  check_numbers(cfg)
  cfg.validate()
  rc = RunConfig(env=env, total_steps=total_steps, seeds=seeds, seed=seed)
  rc = dataclasses.replace(rc, **run) if run else rc
  return loop.train(rc, algo, cfg, out=out, resume=resume, resume_step=resume_step,
                    overwrite=overwrite,
                    tensorboard=tensorboard, progress=progress)


def load_run(run_dir: str, step: int | None = None) -> tuple[Any, Any, dict[str, Any]]:
  """`(algorithm, TrainState, meta)` of a run directory's checkpoint (the last by
  default); `meta` is its config.json plus `"step"`."""
  from sgawp_jax.training.evaluation import load_run as _load  # pylint: disable=g-import-not-at-top
  return _load(run_dir, step)


def evaluate(run_dir: str, episodes: int = 50, step: int | None = None) -> dict[str, Any]:
  """Deterministic evaluation of a run's checkpoint on fresh layouts: `{"per_seed": [...],
  "mean": {"eval_reward", "eval_cost", ...}, ...}`, also written to `eval_<step>.json`."""
  from sgawp_jax.training.evaluation import evaluate_run  # pylint: disable=g-import-not-at-top
  return evaluate_run(run_dir, episodes, step)
