"""The shared pieces of the algorithm contract: episode sums, seed-batched stepping, the
evaluation's `alive` mask, and SGAWP's filter acting inside `iteration`."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.wrappers import wrap_for_training
from sgawp_jax.training import algorithm
from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.sgawp.config import SGAWPConfig
from sgawp_jax.sgawp.agent import SGAWP
from envs.fake import PointMassEnv


def test_episodes_means_are_nan_without_episodes():
  e = algorithm.Episodes(reward=jnp.array([3.0, 0.0]), cost=jnp.array([1.0, 0.0]),
                         count=jnp.array([2.0, 0.0]))
  r, c = (e + e).means()
  np.testing.assert_allclose(r, [1.5, np.nan])
  np.testing.assert_allclose(c, [0.5, np.nan])


def test_flat_roundtrip_and_step_flat_matches_per_seed_steps():
  env = wrap_for_training(PointMassEnv(7), 7)
  keys = algorithm.seed_keys([0, 1])
  state = algorithm.reset_flat(env, keys, 3)
  assert state.obs.shape == (2, 3, 6)
  a = jnp.linspace(-1, 1, 12).reshape(2, 3, 2)
  both = algorithm.step_flat(env, state, a)
  for s in range(2):
    one = env.step(jax.tree.map(lambda x: x[s], state), a[s])
    np.testing.assert_array_equal(both.obs[s], one.obs)


def test_evaluation_counts_only_the_first_episode():
  """Episodes of 5 steps under a 12-step scan: auto-reset goes on, the alive mask stops
  counting, so length is 5 and the return is the first episode's alone."""
  env = wrap_for_training(PointMassEnv(5), 5)
  act = lambda params, obs: jnp.clip(obs[:, 2:4] * params, -1.0, 1.0)  # toward the goal
  params = jnp.array([10.0, 10.0])
  keys = algorithm.seed_keys([3, 4])
  ev = algorithm.evaluate_policy(env, act, params, keys, episodes=2, episode_length=12)
  np.testing.assert_array_equal(ev["eval_length"], [5.0, 5.0])
  # The same 5 steps by hand.
  state = algorithm.reset_flat(env, keys, 2)
  ret = jnp.zeros((2, 2))
  for _ in range(5):
    state = algorithm.step_flat(env, state, jax.vmap(act)(params, state.obs))
    ret = ret + state.reward
  np.testing.assert_allclose(ev["eval_reward"], ret.mean(-1), rtol=1e-6)


def _sgawp():
  cfg = SGAWPConfig(num_envs=4, learning_starts=0, updates_per_iter=1,
                    task=LearnerConfig(algo="sac", hidden=(8,), batch_size=8),
                    safety=LearnerConfig(algo="ddpg", hidden=(8,), batch_size=8,
                                         conservative=True), buffer=BufferConfig(capacity=256))
  return SGAWP(PointMassEnv(20), cfg, episode_length=20, eval_episodes=2)


def test_sgawp_filter_drops_safety_transitions_inside_iteration():
  alg = _sgawp()
  carry = alg.init([0, 1])
  # Warm-up iterations: `_store` filters the same way in every iteration; leaving out the
  # gradient updates leaves out their compile.
  it = jax.jit(lambda c: alg.iteration(c, warmup=True))
  carry, rep = it(carry)  # threshold -inf: every transition kept
  np.testing.assert_array_equal(carry.agent.buffer.size, [8, 8])
  np.testing.assert_array_equal(rep.metrics["safety_kept_frac"], [1.0, 1.0])
  # An impossible threshold for seed 0 only: its safety transitions are all dropped.
  thr = carry.agent.threshold
  value = thr.value.at[0].set(jnp.inf)
  carry = carry.replace(agent=carry.agent.replace(threshold=dataclasses.replace(thr, value=value)))
  carry, rep = it(carry)
  np.testing.assert_array_equal(carry.agent.buffer.size, [12, 16])
  np.testing.assert_array_equal(rep.metrics["safety_kept_frac"], [0.0, 1.0])
  # The dropped ones are the safety policy's: seed 0 holds 8 task and 4 safety transitions.
  pol = np.asarray(carry.agent.buffer.data.policy[0, :12])
  assert (pol == 0).sum() == 8 and (pol == 1).sum() == 4
