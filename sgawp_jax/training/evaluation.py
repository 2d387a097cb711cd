"""The deterministic policies of a trained algorithm, outside the training loop: reloading a
run, per-episode final evaluation (box plots, the final-evaluation table) and videos.

    alg, state, meta = load_run("runs/main/PointGoal2/sac")
    pol = policies(alg, state.alg)          # {"eval": (act, params [S, ...]), ...}
    ev = final_eval(alg, state.alg, keys)   # per-episode returns and costs, [S, M]

`policies` names the same policies each algorithm's own `evaluate` runs ("eval" is the
one the paper's tables report: SGAWP's safety policy; "task_eval" SGAWP's task policy), so
what a video or a box plot shows is what metrics.csv's eval columns measured.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Any

import jax

from sgawp_jax.training import algorithm as alg_mod


def policies(alg: Any, carry: Any) -> dict[str, alg_mod.Policy]:
  """`{prefix: (act, params)}` of `alg`'s deterministic policies; params leaves `[S, ...]`.

  Dispatches on the carry's fields rather than the class so that a new algorithm with
  one of these layouts works unchanged; anything else is a clear error.
  """
  learner_act = lambda mod: (lambda p, o: mod.act(p, o, None, True))
  if hasattr(alg, "safety_learner"):  # SGAWP: safety (target) policy and task policy
    return alg.policies(carry)
  if hasattr(alg, "learner") and hasattr(carry, "learner"):  # SAC / DDPG (-Lag)
    return {"eval": (learner_act(alg.learner), carry.learner)}
  if hasattr(alg, "act_deterministic"):  # PPO / TRPO (-Lag): mean action, normalised obs
    return {"eval": (alg.act_deterministic, (carry.agent.policy, carry.agent.norm))}
  raise ValueError(f"no deterministic policy known for {type(alg).__name__}; add its case "
                   "to sgawp_jax.training.evaluation.policies")


def episode_length(alg: Any) -> int:
  return int(getattr(alg, "episode_length", None) or alg.raw_env.episode_length)


def final_eval(alg: Any, carry: Any, keys: jax.Array, episodes: int) -> dict[str, Any]:
  """Deterministic evaluation with per-episode outputs, as host numpy arrays.

  Args:
    keys: `[S, 2]` eval keys.
  Returns:
    `{prefix}_reward [S]` (mean), ..., `{prefix}_episode_rewards [S, M]`,
    `{prefix}_episode_costs [S, M]` for every prefix of `policies`.
  """
  fn = jax.jit(lambda c, k: alg_mod.evaluate_policies(
      alg.env, policies(alg, c), k, episodes, episode_length(alg), per_episode=True))
  return jax.device_get(fn(carry, keys))


ENV_STATE = "alg/env/"
"""Where the vectorised envs' state sits in a checkpointed `TrainState`."""


def trained_scene(meta: dict[str, Any], scene: str | None) -> str | None:
  """The scene to rebuild a run in: `scene` if the run config named one, else the one its
  env fingerprint records when that run used today's default backend (a family's default
  scene may have changed since it trained), else None (the env's default)."""
  fp = meta.get("env") or {}
  if scene is not None or "scene" not in fp:
    return scene
  from envs import cpu_physics  # pylint: disable=g-import-not-at-top
  return fp["scene"] if fp.get("backend") == cpu_physics.default_backend() else None


def load_trainer(run_dir: str, step: int | None = None, *, episode_len: int | None = None,
                 env: Any = None, eval_episodes: int = 1) -> tuple[Any, Any, dict[str, Any]]:
  """Rebuilds a run directory's `Trainer` and restores a checkpoint (the last by default).

  Returns `(trainer, TrainState, meta)`; `meta` is config.json plus `"step"`. `env`
  replaces the env the config names (same observation and action sizes), e.g. an MJX env
  for rendering; `eval_episodes` sizes the trainer's evaluation.
  """
  from sgawp_jax.training import registry as algos  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.checkpoint import Checkpointer, StructureMismatch  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.config import RunConfig, from_dict  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.loop import Trainer, make_env  # pylint: disable=g-import-not-at-top
  path = os.path.join(run_dir, "config.json")
  if not os.path.exists(path):
    raise ValueError(f"{run_dir} is not a run directory (no config.json)")
  with open(path) as f:
    meta = json.load(f)
  spec = algos.get(meta["algo"])
  run = dataclasses.replace(from_dict(RunConfig, meta["run"]), eval_episodes=eval_episodes)
  if episode_len is not None:
    run = dataclasses.replace(run, episode_length=episode_len)
  cfg = from_dict(spec.config_type, meta["config"])
  ck_dir = os.path.join(run_dir, "checkpoints")
  if not (os.path.isdir(ck_dir) and any(n.isdigit() for n in os.listdir(ck_dir))):
    # Checked before the manager is made: it would create the folder.
    raise ValueError(f"{run_dir} has no checkpoint to load (no {ck_dir}/<step>)")
  env = env if env is not None else make_env(run.env, run.episode_length,
                                            trained_scene(meta, run.scene))
  alg = spec.build(env, cfg, episode_length=run.episode_length, eval_episodes=eval_episodes)
  trainer = Trainer(alg, run)
  ckpt = Checkpointer(ck_dir, run.max_to_keep, meta)
  try:
    try:
      state, step = ckpt.restore(trainer.abstract_state(), step)
    except StructureMismatch as e:
      # Only the env's own state changed shape (a newer scene of the same task): the
      # learners' state is intact, and evaluation resets the envs anyway.
      if not all(p.startswith(ENV_STATE) for p in e.paths):
        raise
      state, step = ckpt.restore(trainer.abstract_state(), step, fresh=trainer.init(),
                                 fresh_prefix=ENV_STATE)
      print(f"{run_dir}: the env state in its checkpoint is of an older version of "
            f"{run.env}'s scene ({', '.join(e.paths[:3])}{' ...' if len(e.paths) > 3 else ''});"
            " loaded the learners' state with fresh env states (fine for evaluation; "
            "resuming would restart the episodes)", file=sys.stderr)
  except FileNotFoundError as e:
    raise ValueError(str(e)) from e
  finally:
    ckpt.close()
  for s, why in getattr(ckpt, "skipped", []):
    print(f"checkpoint at step {s} in {run_dir} is unreadable ({why}); loaded step {step}",
          file=sys.stderr)
  return trainer, state, {**meta, "step": step}


def load_run(run_dir: str, step: int | None = None, *, episode_len: int | None = None,
             env: Any = None) -> tuple[Any, Any, dict[str, Any]]:
  """`load_trainer` returning `(alg, TrainState, meta)`."""
  trainer, state, meta = load_trainer(run_dir, step, episode_len=episode_len, env=env)
  return trainer.alg, state, meta


def final_line(rows: list[dict[str, Any]], episodes: int, *, name: str, env: str) -> str:
  """One line: the last evaluation's ER / ESC (mean over seeds) and how it was measured."""
  mean = lambda k: sum(r[k] for r in rows) / len(rows)
  s = (f"{name} on {env}, step {rows[0]['step']}: eval ER {mean('eval_reward'):.2f}, "
       f"ESC {mean('eval_cost'):.1f}")
  if "task_eval_reward" in rows[0]:
    s += f" (task policy ER {mean('task_eval_reward'):.2f}, ESC {mean('task_eval_cost'):.1f})"
  return s + f"; mean of {len(rows)} seed(s) x {episodes} deterministic episodes"


def evaluate_run(run_dir: str, episodes: int = 50, step: int | None = None) -> dict[str, Any]:
  """Evaluates a run's checkpoint; writes and returns `eval_<step>.json` (per seed and mean)."""
  import jax  # pylint: disable=g-import-not-at-top
  if episodes <= 0:
    raise ValueError(f"episodes must be positive, got {episodes}")
  trainer, state, meta = load_trainer(run_dir, step, eval_episodes=episodes)
  step, run = meta["step"], trainer.run
  ev = jax.device_get(trainer.evaluate(state, trainer.eval_keys(step + 1)))
  per_seed = [{"seed": s, **{k: float(v[i]) for k, v in ev.items()}}
              for i, s in enumerate(trainer.seeds)]
  mean = {k: float(sum(r[k] for r in per_seed) / len(per_seed)) for k in ev}
  out = {"run": run_dir, "step": step, "episodes": episodes, "name": meta["name"],
         "env": run.env, "per_seed": per_seed, "mean": mean}
  with open(os.path.join(run_dir, f"eval_{step}.json"), "w") as f:
    json.dump(out, f, indent=2)
  return out
