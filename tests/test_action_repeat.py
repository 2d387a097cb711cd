"""Action repeat (`SGAWPConfig.action_repeat`, `envs.wrappers.ActionRepeatWrapper`): one
decision spans k env steps, with reward and cost summed and budgets kept in env steps.
And the budget in the state (`SGAWPConfig.budget_in_state`, `envs.wrappers.BudgetWrapper`,
Saute RL), which SGAWP builds alongside it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import wrappers
from sgawp_jax.training import loop
from sgawp_jax.sgawp.config import SGAWPConfig
from sgawp_jax.sgawp import presets
from sgawp_jax.sgawp.presets import with_action_repeat
from conftest import NUM_ENVS, SHORT_EPISODE
from test_wrappers import CountingEnv

K = 3


@pytest.mark.parametrize("jit", [True, False])
def test_a_decision_is_k_steps_with_summed_reward_cost_and_metrics(jit):
  inner, env = CountingEnv(), wrappers.ActionRepeatWrapper(CountingEnv(), K)
  step = jax.jit(env.step) if jit else env.step
  state = env.reset(jax.random.PRNGKey(0))
  a = jnp.array([0.5, 0.0])
  ref = state
  for _ in range(K):
    ref = inner.step(ref, a)
  out = step(state, a)
  assert int(out.data) == K  # the env advanced k steps
  np.testing.assert_array_equal(out.obs, ref.obs)
  assert float(out.reward) == 0.5 * K
  assert float(out.cost) == 1.0  # CountingEnv's cost falls on step 3 only
  assert float(out.metrics["x"]) == 0.5 * K
  out2 = step(out, a)  # steps 4-6: the cost of step 6
  assert int(out2.data) == 2 * K and float(out2.cost) == 1.0


def test_an_ending_inner_step_is_the_last_one_counted():
  env = wrappers.ActionRepeatWrapper(CountingEnv(), K)
  state = env.reset(jax.random.PRNGKey(1))
  out = jax.jit(env.step)(state, jnp.array([1.0, 1.0]))  # terminates on the first step
  assert bool(out.terminated) and int(out.data) == 1
  assert float(out.reward) == 1.0 and float(out.cost) == 0.0


@pytest.mark.slow  # ~60-90 s of MJX compiles; the CountingEnv tests above cover the logic
def test_real_env_decision_equals_two_env_steps(envcache):
  """PointGoal0 through the training wrappers: one decision of k = 2 is two env steps."""
  ref = envcache.wrapped("PointGoal0", SHORT_EPISODE)  # shares the wrappers tests' compile
  env = wrappers.wrap_for_training(
      wrappers.ActionRepeatWrapper(envcache.env("PointGoal0"), 2), SHORT_EPISODE // 2)
  keys = jax.random.split(jax.random.PRNGKey(0), NUM_ENVS)  # the shared compile's batch
  a = jnp.tile(jnp.array([[1.0, 0.5], [-0.5, 1.0]]), (NUM_ENVS // 2, 1))
  s1 = ref.reset(keys)
  r1 = ref.step(s1, a)
  r2 = ref.step(r1, a)
  out = jax.jit(env.step)(env.reset(keys), a)
  np.testing.assert_allclose(out.obs, r2.obs, atol=1e-6)
  np.testing.assert_allclose(out.reward, r1.reward + r2.reward, atol=1e-6)
  np.testing.assert_array_equal(out.cost, r1.cost + r2.cost)
  np.testing.assert_array_equal(out.info["steps"], 1)


def test_episode_length_is_in_decisions():
  env = wrappers.ActionRepeatWrapper(CountingEnv(), 4)
  assert env.episode_length == 250 and env.action_repeat == 4
  with pytest.raises(ValueError, match=">= 1"):
    wrappers.ActionRepeatWrapper(CountingEnv(), 0)


def test_with_action_repeat_keeps_time_scales_in_env_steps():
  p = presets.preset("guided")
  p = dataclasses.replace(p, safety=dataclasses.replace(p.safety, cost_gamma=0.95))
  r = with_action_repeat(p, 4)
  assert r.action_repeat == 4
  assert r.task.gamma == pytest.approx(0.99 ** 4) and r.safety.gamma == pytest.approx(0.99 ** 4)
  assert r.safety.cost_gamma == pytest.approx(0.95 ** 4) and r.task.cost_gamma is None
  assert r.lagrange.lr == pytest.approx(8e-4)
  assert with_action_repeat(p, 4, lagrange_lr=1e-3).lagrange.lr == 1e-3
  # The bonus is paid per transition of 4 env steps: 4x per transition, the same per step.
  assert r.curiosity.scale == pytest.approx(4 * p.curiosity.scale)
  assert with_action_repeat(p, 4, curiosity_scale=0.5).curiosity.scale == 0.5
  assert r.task.tau == p.task.tau and r.task.actor_lr == p.task.actor_lr  # per update
  # Repeats compose: held 2 then 2 is held 4, with the same discounts and lr.
  two = with_action_repeat(with_action_repeat(p, 2), 2)
  assert two.action_repeat == 4 and two.task.gamma == pytest.approx(r.task.gamma)
  assert two.lagrange.lr == pytest.approx(r.lagrange.lr)
  assert two.curiosity.scale == pytest.approx(r.curiosity.scale)
  assert with_action_repeat(p, 1) == p
  with pytest.raises(ValueError, match=">= 1"):
    with_action_repeat(p, 0)


def _tiny(**overrides):
  p = presets.preset("guided")
  small = lambda lc: dataclasses.replace(lc, hidden=(16,), batch_size=8)
  return dataclasses.replace(
      p, task=small(p.task), safety=small(p.safety),
      curiosity=dataclasses.replace(p.curiosity, feature_dim=4, hidden=(8,)),
      num_envs=2, updates_per_iter=1, learning_starts=0, **overrides)


def test_sgawp_counts_env_steps_and_evaluates_in_env_steps():
  """One SGAWP build with both flags (one compile): the repeat's step counts and the
  budget's extra obs entry through acting, storing, learning and evaluating."""
  from sgawp_jax.sgawp.agent import SGAWP
  env = loop.make_env("fake:PointMass")
  cfg = _tiny(action_repeat=2, budget_in_state=True, budget_penalty=0.5)
  sg = SGAWP(env, cfg, episode_length=40, eval_episodes=2)
  assert sg.steps_per_iter == 2 * 2 * 2 and sg.episode_length == 20
  assert sg.spec.obs_size == env.observation_size + 1
  carry = sg.init([0, 1])
  carry, rep = jax.jit(sg.iteration)(carry)
  assert carry.agent.buffer.size.tolist() == [4, 4]  # one transition per decision
  assert carry.env.obs.shape[-1] == env.observation_size + 1
  np.testing.assert_array_equal(carry.env.obs[..., -1], carry.env.info["budget_left"])
  ev = jax.jit(sg.evaluate)(carry, jax.random.split(jax.random.PRNGKey(0), 2))
  # The fake env never ends early: a full episode is 40 env steps (20 decisions).
  np.testing.assert_array_equal(ev["eval_length"], [40.0, 40.0])
  np.testing.assert_allclose(ev["eval_cost_rate"], ev["eval_cost"] / 40.0, rtol=1e-6)
  with pytest.raises(ValueError, match="does not divide"):
    SGAWP(env, _tiny(action_repeat=3), episode_length=40)
  with pytest.raises(ValueError, match="action_repeat must be positive"):
    SGAWPConfig(action_repeat=0).validate()
  with pytest.raises(ValueError, match="budget_penalty"):
    dataclasses.replace(cfg, budget_penalty=-1.0).validate()


# ---- the budget in the state (Saute) ------------------------------------------------------

class SizedCountingEnv(CountingEnv):
  observation_size = 2


def test_budget_left_is_the_last_obs_entry_and_falls_with_cost():
  env = wrappers.BudgetWrapper(SizedCountingEnv(), budget=2.0)
  assert env.observation_size == 3
  state = env.reset(jax.random.PRNGKey(0))
  assert float(state.obs[-1]) == 1.0 and state.obs.shape == (3,)
  step = jax.jit(env.step)
  zs = []
  for _ in range(7):  # CountingEnv's cost falls on steps 3 and 6
    state = step(state, jnp.array([0.0, 0.0]))
    zs.append(float(state.obs[-1]))
  assert zs == [1.0, 1.0, 0.5, 0.5, 0.5, 0.0, 0.0]  # floored at 0
  assert int(state.data) == 7 and float(state.obs[1]) == 7.0  # the env's own obs intact
  with pytest.raises(ValueError, match="positive"):
    wrappers.BudgetWrapper(CountingEnv(), 0.0)


def test_auto_reset_restores_the_budget_and_repeat_spends_it():
  env = wrappers.wrap_for_training(
      wrappers.ActionRepeatWrapper(wrappers.BudgetWrapper(CountingEnv(), 1.0), 3), 2)
  state = env.reset(jax.random.split(jax.random.PRNGKey(0), 2))
  state = env.step(state, jnp.zeros((2, 2)))  # steps 1-3: the cost of step 3 spends it
  np.testing.assert_array_equal(state.obs[:, -1], [0.0, 0.0])
  state = env.step(state, jnp.zeros((2, 2)))  # the end of the 2-decision episode
  np.testing.assert_array_equal(state.info["final_obs"][:, -1], [0.0, 0.0])
  np.testing.assert_array_equal(state.obs[:, -1], [1.0, 1.0])  # a fresh budget


@pytest.mark.parametrize("jit", [True, False])
def test_saute_reward_is_the_penalty_only_into_a_spent_budget(jit):
  from sgawp_jax.sgawp.agent import saute_reward
  f = jax.jit(saute_reward, static_argnums=2) if jit else saute_reward
  next_obs = jnp.array([[0.3, 1.0], [0.3, 0.04], [0.3, 0.0], [9.0, 0.0]])
  np.testing.assert_allclose(f(jnp.array([0.1, -0.2, 0.7, 1.0]), next_obs, 0.5),
                             [0.1, -0.2, -0.5, -0.5])

