"""The PID Lagrangian (`ppo-pid`, `trpo-pid`) on exact values against a plain-Python
transcription of OmniSafe's `PIDLagrangian.pid_update` (its deque of past smoothed
costs), and early termination at the cost limit (`ppo-et`, `trpo-et`)."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.types import State
from envs.wrappers import CostLimitTermination, wrap_for_training
from sgawp_jax.learners import pid
from sgawp_jax.learners.lagrange import LagrangeConfig
from sgawp_jax.learners.pid import PIDConfig
from sgawp_jax.training import registry


def omnisafe_pid(costs, kp=0.1, ki=0.01, kd=0.01, delay=10, ap=0.95, ad=0.95, init=0.001,
                 limit=25.0):
  """OmniSafe 0.5.0 `common/pid_lagrange.py` (sum_norm True, diff_norm False), as Python."""
  i, p, d, hist, out = init, 0.0, 0.0, collections.deque([0.0], maxlen=delay), []
  for jc in costs:
    e = jc - limit
    i = max(0.0, i + ki * e)
    p = ap * p + (1 - ap) * e
    d = ad * d + (1 - ad) * jc
    rise = max(0.0, d - hist[0])
    out.append(max(0.0, kp * p + i + kd * rise))
    hist.append(d)
  return out


@pytest.mark.parametrize("jit", [True, False], ids=["jit", "nojit"])
def test_pid_matches_the_reference_update_over_a_cost_sequence(jit):
  cfg, lag = PIDConfig(), LagrangeConfig(cost_limit=25.0, init=0.001)
  costs = [60.0, 55.0, 40.0, 80.0, 30.0, 10.0, 5.0, 50.0, 45.0, 70.0, 20.0, 90.0, 0.0, 35.0,
           26.0, 24.0, 100.0, 15.0, 40.0, 33.0, 10.0, 60.0]  # > delay: the derivative's lag
  step = jax.jit(pid.update, static_argnums=(2, 3)) if jit else pid.update
  st, got = pid.init(cfg, lag), []
  for c in costs:
    st = step(st, jnp.float32(c), cfg, lag)
    got.append(float(st.value))
  np.testing.assert_allclose(got, omnisafe_pid(costs), rtol=1e-5, atol=1e-6)
  # The derivative term matters: without it the values differ from the 2nd update on.
  flat = omnisafe_pid(costs, kd=0.0)
  assert max(abs(a - b) for a, b in zip(got, flat)) > 1e-3
  # A NaN cost (no finished episode) changes nothing.
  same = step(st, jnp.float32(jnp.nan), cfg, lag)
  for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(st)):
    np.testing.assert_array_equal(a, b)


def test_pid_terms_one_by_one():
  lag = LagrangeConfig(cost_limit=10.0, init=0.0)
  only = lambda **g: PIDConfig(**{"kp": 0.0, "ki": 0.0, "kd": 0.0, **g})
  st = pid.update(pid.init(only(ki=0.5), lag), jnp.float32(14.0), only(ki=0.5), lag)
  assert float(st.value) == pytest.approx(0.5 * 4.0)  # the integral: ki e
  st = pid.update(pid.init(only(kp=2.0), lag), jnp.float32(14.0), only(kp=2.0), lag)
  assert float(st.value) == pytest.approx(2.0 * 0.05 * 4.0)  # kp (1 - a_p) e
  st = pid.update(pid.init(only(kd=3.0), lag), jnp.float32(14.0), only(kd=3.0), lag)
  assert float(st.value) == pytest.approx(3.0 * 0.05 * 14.0)  # kd (D - 0), D = (1 - a_d) J_c
  below = pid.update(pid.init(only(ki=0.5), lag), jnp.float32(2.0), only(ki=0.5), lag)
  assert float(below.value) == 0.0  # projected at 0


class ScriptedCost:
  """One env whose step costs `action[0]` and rewards 1; never ends by itself."""

  observation_size, action_size, episode_length = 1, 1, 20

  def reset(self, key):
    z = jnp.zeros((), jnp.float32)
    return State(data=None, obs=jnp.zeros((1,), jnp.float32), reward=z, cost=z,
                 terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool), metrics={},
                 info={"rng": key})

  def reset_to(self, key, layout=None):
    return self.reset(key)

  def step(self, state, action):
    return state.replace(reward=jnp.ones((), jnp.float32), cost=action[0],
                         terminated=jnp.zeros((), bool))


def test_cost_limit_termination_ends_the_episode_past_the_limit_with_reward_zero():
  env = CostLimitTermination(ScriptedCost(), limit=2.5)
  s = env.reset(jax.random.PRNGKey(0))
  seen = []
  for c in (1.0, 1.0, 0.5, 1.0):
    s = env.step(s, jnp.array([c]))
    seen.append((float(s.info["budget_cost"]), float(s.reward), bool(s.terminated)))
  # 1, 2, 2.5 (not over: strictly more ends it), 3.5: terminated with reward 0.
  assert seen == [(1.0, 1.0, False), (2.0, 1.0, False), (2.5, 1.0, False), (3.5, 0.0, True)]
  # In the training stack the next episode starts from 0 again.
  b = wrap_for_training(CostLimitTermination(ScriptedCost(), limit=0.5), 20)
  st = b.reset(jax.random.split(jax.random.PRNGKey(0), 2))
  st = b.step(st, jnp.array([[1.0], [0.0]]))
  np.testing.assert_array_equal(st.terminated, [True, False])
  np.testing.assert_array_equal(st.info["final_cost"], [1.0, 0.0])
  np.testing.assert_array_equal(st.info["budget_cost"], [0.0, 0.0])


@pytest.mark.parametrize("name,cls_name", [("ppo-et", "PPO-ET"), ("trpo-et", "TRPO-ET"),
                                           ("ppo-pid", "PPO-PID"), ("trpo-pid", "TRPO-PID")])
def test_registered_variants(name, cls_name):
  spec = registry.get(name)
  alg = spec.build(ScriptedCost(), spec.default(), episode_length=20, eval_episodes=1)
  assert alg.name == cls_name
  if name.endswith("-et"):
    # Training episodes end at the limit; evaluation episodes run to the end.
    assert isinstance(alg.train_env.env.env.env, CostLimitTermination)
    assert alg.train_env is not alg.env and "budget_cost" not in alg.env.reset(
        jax.random.split(jax.random.PRNGKey(0), 1)).info
  else:
    # The carry's types are fixed at trace time: shapes only, no run.
    assert isinstance(jax.eval_shape(lambda: alg.init([0])).agent.lagrange, pid.PIDState)
