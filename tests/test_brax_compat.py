"""The brax adapter: the State mapping, and `brax.training.agents.ppo.train` runs on it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs import base as brax_base

import envs
from envs.brax_compat import BraxEnv


def test_adapter_maps_the_state(envcache):
  c = envcache.get("PointGoal0")
  benv = envs.to_brax(c.env)
  assert isinstance(benv, brax_base.Env) and isinstance(benv, BraxEnv)
  assert benv.observation_size == c.env.observation_size == 28
  assert benv.action_size == 2 and benv.backend == "mjx"
  s = c.reset(jax.random.PRNGKey(0))
  b = BraxEnv._to_brax(s, {"steps": jnp.array(3)}, {"reward": jnp.array(0.5)})
  assert isinstance(b, brax_base.State)
  assert b.pipeline_state is s  # physics and task bookkeeping travel together
  np.testing.assert_array_equal(b.obs, s.obs)
  assert b.done.dtype == jnp.float32 and float(b.done) == 0.0
  assert int(b.info["steps"]) == 3 and float(b.info["truncation"]) == 0.0
  assert "cost" in b.metrics and "cost/hazards" in b.metrics
  assert float(b.metrics["reward"]) == 0.5  # a wrapper's metric is kept
  # A termination is brax's done (no truncation); the env's own truncation is both.
  term = BraxEnv._to_brax(s.replace(terminated=jnp.array(True), cost=jnp.array(1.0)), {}, {})
  assert float(term.done) == 1.0 and float(term.info["truncation"]) == 0.0
  assert float(term.metrics["cost"]) == 1.0 and float(term.info["cost"]) == 1.0
  trunc = BraxEnv._to_brax(s.replace(truncated=jnp.array(True)), {}, {})
  assert float(trunc.done) == 1.0 and float(trunc.info["truncation"]) == 1.0


@pytest.mark.slow  # a brax PPO training run (~25 s cold); the wrapper contract above stays
def test_ppo_train_runs_on_point_goal0():
  from brax.training.agents.ppo import train as ppo  # pylint: disable=g-import-not-at-top

  # The C-MuJoCo backend (the CPU default): brax's training program compiles in seconds
  # around its host call, where the MJX one takes over a minute here. The MJX env under
  # brax's wrappers is the slow test below.
  env = envs.to_brax(envs.make("PointGoal0", backend="mujoco"))
  progress = []
  make_policy, params, metrics = ppo.train(
      env, num_timesteps=80, episode_length=20, num_envs=4, batch_size=4,
      num_minibatches=2, unroll_length=5, num_updates_per_batch=1, num_evals=1,
      num_eval_envs=4, seed=0, progress_fn=lambda step, m: progress.append((step, m)))
  # Parameters: normalizer, policy, value; all finite.
  leaves = jax.tree.leaves(params)
  assert leaves and all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
  # Metrics: eval reward and cost (our cost flows into brax's episode metrics), losses.
  for key in ("eval/episode_reward", "eval/episode_cost", "training/total_loss"):
    assert key in metrics, sorted(metrics)
  assert all(np.all(np.isfinite(np.asarray(v))) for v in metrics.values())
  assert len(progress) == 1 and progress[-1][0] >= 80
  # The trained policy acts on our observations.
  policy = make_policy(params, deterministic=True)
  obs = jnp.zeros((3, env.observation_size))
  action, _ = policy(obs, jax.random.PRNGKey(1))
  assert action.shape == (3, env.action_size) and bool(jnp.all(jnp.abs(action) <= 1))


@pytest.mark.slow  # two MJX compiles under brax's wrappers: ~1-3 min here
def test_fresh_layout_wrapper_draws_new_layouts_where_brax_replays():
  from brax.envs.wrappers import training as bt  # pylint: disable=g-import-not-at-top
  from envs.brax_compat import wrap_fresh_layouts  # pylint: disable=g-import-not-at-top

  base = envs.to_brax(envs.make("PointGoal0", backend="mjx"))
  keys = jax.random.split(jax.random.PRNGKey(0), 3)
  act = jnp.zeros((3, base.action_size))
  goals = {}
  for name, wrapped in (("fresh", wrap_fresh_layouts(base, episode_length=2)),
                        ("brax", bt.wrap(base, episode_length=2))):
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    s = reset(keys)
    seen = [np.asarray(s.pipeline_state.info["goal_xy"])]
    for _ in range(2):  # two episodes of 2 steps
      s = step(step(s, act), act)
      assert np.all(np.asarray(s.done) == 1.0)
      seen.append(np.asarray(s.pipeline_state.info["goal_xy"]))
    goals[name] = seen
  assert all(np.array_equal(g, goals["brax"][0]) for g in goals["brax"])  # brax replays
  f = goals["fresh"]
  assert not np.allclose(f[0], f[1]) and not np.allclose(f[1], f[2])  # new layouts
  assert np.array_equal(f[0], goals["brax"][0])  # same first layout from the same keys
