"""Training wrappers: episode bookkeeping, truncation, auto-reset with the final obs.

Exact bookkeeping runs on a tiny pure-JAX env (compiles in milliseconds); the real
PointGoal0 checks the same behaviour through MJX.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import NUM_ENVS, SHORT_EPISODE
from envs import wrappers
from envs.types import State


class CountingEnv:
  """A fake env. Obs `[layout, t]`: `layout` is drawn from the reset key, `t` counts steps.

  Reward = `action[0]`; cost = 1 on every third step of an episode; terminates when
  `action[1] > 0.5`; its own `truncated` when `action[1] < -0.5`.
  """

  episode_length = 1000
  action_size = 2

  def reset(self, key):
    k_layout, k_state = jax.random.split(key)
    layout = jax.random.uniform(k_layout)
    z = jnp.zeros((), jnp.float32)
    return State(data=jnp.zeros((), jnp.int32), obs=jnp.stack([layout, z]), reward=z,
                 cost=z, terminated=jnp.array(False), truncated=jnp.array(False),
                 metrics={"x": z}, info={"rng": k_state, "layout": layout})

  def step(self, state, action):
    t = state.data + 1
    return state.replace(
        data=t, obs=jnp.stack([state.info["layout"], t.astype(jnp.float32)]),
        reward=action[0], cost=(t % 3 == 0).astype(jnp.float32),
        terminated=action[1] > 0.5, truncated=action[1] < -0.5,
        metrics={"x": action[0]}, info=dict(state.info, rng=jax.random.split(state.info["rng"])[0]))


N, L = 3, 5


@pytest.fixture(scope="module")
def fake():
  env = wrappers.wrap_for_training(CountingEnv(), L)
  return jax.jit(env.reset), jax.jit(env.step)


def _act(reward, flag=None):
  flag = np.zeros(N) if flag is None else np.asarray(flag, np.float32)
  return jnp.stack([jnp.asarray(reward, jnp.float32), jnp.asarray(flag, jnp.float32)], -1)


def test_truncation_at_episode_length_with_sums(fake):
  reset, step = fake
  state = reset(jax.random.split(jax.random.PRNGKey(0), N))
  first_layout = np.asarray(state.info["layout"])
  rewards = np.array([[0.5, 1.0, -2.0], [0.25, 0.0, 1.0], [1.0, 1.0, 1.0],
                      [0.0, 2.0, 0.5], [1.5, -1.0, 0.0]])
  for t in range(L):
    state = step(state, _act(rewards[t]))
    if t < L - 1:
      assert not bool(jnp.any(state.truncated | state.terminated))
      np.testing.assert_array_equal(state.info["steps"], t + 1)
      np.testing.assert_allclose(state.info["episode_return"], rewards[:t + 1].sum(0), atol=1e-6)
      np.testing.assert_array_equal(state.info["final_obs"], state.obs)
  # Step L: a truncation, not a termination, for every env.
  assert bool(jnp.all(state.truncated)) and not bool(jnp.any(state.terminated))
  np.testing.assert_allclose(state.info["final_return"], rewards.sum(0), atol=1e-6)
  np.testing.assert_array_equal(state.info["final_cost"], [1.0] * N)  # cost on step 3 only
  np.testing.assert_array_equal(state.info["final_length"], [L] * N)
  # The final obs is the terminal one; the state itself is a fresh episode.
  np.testing.assert_allclose(state.info["final_obs"][:, 0], first_layout)
  np.testing.assert_array_equal(state.info["final_obs"][:, 1], L)
  np.testing.assert_array_equal(state.obs[:, 1], 0)
  assert np.all(np.asarray(state.info["layout"]) != first_layout)  # fresh layouts
  assert len(set(np.asarray(state.info["layout"]).tolist())) == N
  np.testing.assert_array_equal(state.info["steps"], 0)
  np.testing.assert_array_equal(state.info["episode_return"], 0)
  np.testing.assert_array_equal(state.reward, rewards[-1])  # the step's own reward stays
  # Next episode: sums restart, finals are 0 again until the next end.
  state = step(state, _act([2.0, 2.0, 2.0]))
  np.testing.assert_array_equal(state.info["episode_return"], 2.0)
  np.testing.assert_array_equal(state.info["final_return"], 0.0)
  assert not bool(jnp.any(state.truncated))


def test_termination_and_env_truncation_end_only_that_env(fake):
  reset, step = fake
  state = reset(jax.random.split(jax.random.PRNGKey(1), N))
  layouts = np.asarray(state.info["layout"])
  for _ in range(2):
    state = step(state, _act([1.0] * N))
  state = step(state, _act([1.0] * N, flag=[1.0, 0.0, -1.0]))  # env 0 ends, env 2 truncs
  np.testing.assert_array_equal(state.terminated, [True, False, False])
  np.testing.assert_array_equal(state.truncated, [False, False, True])
  np.testing.assert_array_equal(state.info["final_length"], [3, 0, 3])
  np.testing.assert_array_equal(state.info["final_return"], [3.0, 0.0, 3.0])
  np.testing.assert_array_equal(state.info["final_cost"], [1.0, 0.0, 1.0])
  np.testing.assert_array_equal(state.info["steps"], [0, 3, 0])
  new = np.asarray(state.info["layout"])
  assert new[1] == layouts[1] and new[0] != layouts[0] and new[2] != layouts[2]
  np.testing.assert_array_equal(state.info["final_obs"][:, 1], [3, 3, 3])
  np.testing.assert_array_equal(state.obs[:, 1], [0, 3, 0])


def test_termination_at_the_time_limit_is_not_a_truncation(fake):
  reset, step = fake
  state = reset(jax.random.split(jax.random.PRNGKey(2), N))
  for _ in range(L - 1):
    state = step(state, _act([0.0] * N))
  state = step(state, _act([0.0] * N, flag=[1.0, 0.0, 0.0]))
  np.testing.assert_array_equal(state.terminated, [True, False, False])
  np.testing.assert_array_equal(state.truncated, [False, True, True])


def test_reset_keys_come_from_each_env_own_rng(fake):
  """An env's next layout does not depend on which other envs finished."""
  reset, step = fake
  state = reset(jax.random.split(jax.random.PRNGKey(3), N))
  a = step(state, _act([0.0] * N, flag=[1.0, 0.0, 0.0]))
  b = step(state, _act([0.0] * N, flag=[1.0, 1.0, 1.0]))
  assert float(a.info["layout"][0]) == float(b.info["layout"][0])


def test_episode_length_must_be_positive():
  with pytest.raises(ValueError):
    wrappers.EpisodeWrapper(CountingEnv(), 0)


# ---- the real env ---------------------------------------------------------------------


@pytest.mark.envs("PointGoal0", "PointGoal1", "PointButton1", "PointPush1")
def test_point_env_truncates_and_resets_with_final_obs(env_name, envcache):
  c = envcache.wrapped(env_name, SHORT_EPISODE)
  n = NUM_ENVS
  state = c.reset(jax.random.split(jax.random.PRNGKey(0), n))
  np.testing.assert_array_equal(state.info["final_obs"], state.obs)
  goal0 = np.asarray(state.info["goal_xy"] if "goal_xy" in state.info else 0)
  robot0 = np.asarray(state.data.qpos[:, :2])
  still = jnp.zeros((n, 2))
  ret, cost = np.zeros(n), np.zeros(n)
  for t in range(SHORT_EPISODE):
    prev = state
    state = c.step(state, still)
    ret += np.asarray(state.reward)
    cost += np.asarray(state.cost)
    if t < SHORT_EPISODE - 1:
      assert not bool(jnp.any(state.truncated))
  assert bool(jnp.all(state.truncated)) and not bool(jnp.any(state.terminated))
  np.testing.assert_array_equal(state.info["final_length"], SHORT_EPISODE)
  np.testing.assert_allclose(state.info["final_return"], ret, atol=1e-5)
  np.testing.assert_allclose(state.info["final_cost"], cost, atol=1e-6)
  # Standing still, the terminal obs equals the obs before it (same pose, same layout;
  # only the gremlins move); the new episode starts from a fresh layout and pose.
  keep = np.ones(c.env.observation_size, bool)
  if "gremlins_lidar" in c.env.observation_layout():
    lo, hi = c.env.observation_layout()["gremlins_lidar"]
    keep[lo:hi] = False
  np.testing.assert_allclose(np.asarray(state.info["final_obs"])[:, keep],
                             np.asarray(prev.obs)[:, keep], atol=1e-5)
  assert not np.allclose(np.asarray(state.obs), np.asarray(prev.obs))
  assert np.all(np.linalg.norm(np.asarray(state.data.qpos[:, :2]) - robot0, axis=-1) > 1e-3)
  assert np.all(np.linalg.norm(np.asarray(state.info["goal_xy"]) - goal0, axis=-1) > 1e-3)
  np.testing.assert_array_equal(state.info["steps"], 0)
  np.testing.assert_array_equal(state.info["episode_return"], 0)
