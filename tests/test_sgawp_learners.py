"""SAC / DDPG learners: the conservative target, termination vs truncation, trace counts,
and the constrained-bandit probe (the conservative critic prefers the safe arm)."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners import buffer as buf
from sgawp_jax import learners
from sgawp_jax.learners.networks import sample_tanh_gaussian
from sgawp_jax.learners.config import LearnerConfig
from envs.fake import ConstrainedBandit

SPEC = learners.Spec(obs_size=1, action_size=1)


class TargetTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_td_target_formula(self):
    f = self.variant(lambda r, c, t, v: learners.td_target(r, c, t, v, gamma=0.9, cost_coef=1.0))
    r, c = jnp.array([1.0, 1.0, 0.5]), jnp.array([1.0, 0.0, 1.0])
    t, v = jnp.array([False, True, False]), jnp.array([2.0, 2.0, -1.0])
    np.testing.assert_allclose(f(r, c, t, v), [1 + 0.9 * 2 - 1, 1.0, 0.5 - 0.9 - 1], rtol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_plain_target_ignores_cost(self):
    f = self.variant(lambda c: learners.td_target(jnp.ones(2), c, jnp.zeros(2, bool),
                                                  jnp.zeros(2), gamma=0.9, cost_coef=0.0))
    np.testing.assert_allclose(f(jnp.array([0.0, 1.0])), [1.0, 1.0])


def _batch(b=4, terminated=False, truncated=False):
  return buf.Transition(obs=jnp.ones((b, 1)), action=jnp.zeros((b, 1)), reward=jnp.full((b,), 0.7),
                        cost=jnp.ones((b,)), next_obs=jnp.ones((b, 1)),
                        terminated=jnp.full((b,), terminated), truncated=jnp.full((b,), truncated),
                        policy=jnp.zeros((b,), jnp.int8))


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_termination_stops_bootstrap_truncation_does_not(algo):
  mod = learners.get(algo)
  cfg = LearnerConfig(algo=algo, hidden=(8,), conservative=True, gamma=0.9)
  st = mod.init(jax.random.PRNGKey(0), SPEC, cfg)
  key = jax.random.PRNGKey(1)
  _, aux_term = mod.critic_loss(st.critic_params, st, _batch(terminated=True), key)
  _, aux_trunc = mod.critic_loss(st.critic_params, st, _batch(truncated=True), key)
  np.testing.assert_allclose(aux_term["target"], 0.7 - 1.0, rtol=1e-6)  # y = r - c exactly
  # Truncated: y = r - c + gamma * V'(s') with V' the target critic at the next action.
  b = _batch(truncated=True)
  _, critic = mod._nets(cfg, SPEC)
  if algo == "ddpg":
    actor, _ = mod._nets(cfg, SPEC)
    next_v = critic.apply(st.target_critic_params, b.next_obs,
                          actor.apply(st.target_actor_params, b.next_obs))[0]
  else:  # the same key draws the same next action inside critic_loss
    actor, _ = mod._nets(cfg, SPEC)
    mean, log_std = actor.apply(st.actor_params, b.next_obs)
    a, logp = sample_tanh_gaussian(mean, log_std, key)
    next_v = (critic.apply(st.target_critic_params, b.next_obs, a).min(0)
              - jnp.exp(st.log_alpha) * logp)
  np.testing.assert_allclose(aux_trunc["target"], jnp.mean(0.7 - 1.0 + 0.9 * next_v), rtol=1e-5)
  assert abs(float(aux_trunc["target"]) - (0.7 - 1.0)) > 1e-4


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_update_traces_once_and_is_finite(algo):
  mod = learners.get(algo)
  st = mod.init(jax.random.PRNGKey(0), SPEC, LearnerConfig(algo=algo, hidden=(8,)))
  update = jax.jit(chex.assert_max_traces(mod.update, n=1))
  for i in range(3):
    st, m = update(st, _batch(), jax.random.PRNGKey(i))
  chex.assert_tree_all_finite((st, m))
  assert int(st.steps) == 3


def _bandit_policy(algo, conservative, steps=400):
  """Trains offline on uniform bandit pulls; returns (deterministic action, Q(risky), Q(safe))."""
  mod = learners.get(algo)
  cfg = LearnerConfig(algo=algo, hidden=(32, 32), conservative=conservative, actor_lr=3e-3,
                      critic_lr=3e-3, batch_size=256, init_alpha=0.05)
  st = mod.init(jax.random.PRNGKey(0), SPEC, cfg)
  a = jax.random.uniform(jax.random.PRNGKey(1), (2048, 1), minval=-1, maxval=1)
  r, c = ConstrainedBandit.outcome(a[:, 0])
  b = buf.BufferState(data=buf.Transition(
      obs=jnp.ones((2048, 1)), action=a, reward=r, cost=c, next_obs=jnp.ones((2048, 1)),
      terminated=jnp.ones(2048, bool), truncated=jnp.zeros(2048, bool),
      policy=jnp.zeros(2048, jnp.int8)), insert=jnp.asarray(0), size=jnp.asarray(2048))

  @jax.jit
  def run(st):
    def body(s, k):
      k1, k2 = jax.random.split(k)
      return mod.update(s, buf.sample(b, k1, 256), k2)[0], None
    return jax.lax.scan(body, st, jax.random.split(jax.random.PRNGKey(2), steps))[0]

  st = run(st)
  action = float(mod.act(st, jnp.ones((1, 1)), None, deterministic=True)[0, 0])
  _, critic = mod._nets(cfg, SPEC)
  q = critic.apply(st.critic_params, jnp.ones((2, 1)), jnp.array([[0.5], [-0.5]])).min(0)
  return action, float(q[0]), float(q[1])


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_probe_bandit_conservative_critic_prefers_safe_arm(algo):
  # Risky arm (a > 0): reward 1, cost 1. Safe arm: reward 0.5, cost 0.
  act_plain, q_risky, q_safe = _bandit_policy(algo, conservative=False)
  assert act_plain > 0 and q_risky > q_safe  # plain learner takes the risky arm
  np.testing.assert_allclose([q_risky, q_safe], [1.0, 0.5], atol=0.1)
  act_cons, q_risky, q_safe = _bandit_policy(algo, conservative=True)
  assert act_cons < 0 and q_safe > q_risky  # r - c: 0.5 (safe) beats 0 (risky)
  np.testing.assert_allclose([q_risky, q_safe], [0.0, 0.5], atol=0.1)


def test_unknown_learner_and_bad_config_raise():
  with pytest.raises(ValueError, match="unknown learner"):
    learners.get("ppo")
  with pytest.raises(ValueError):
    learners.sac.init(jax.random.PRNGKey(0), SPEC, LearnerConfig(batch_size=0))
  with pytest.raises(ValueError):
    learners.Spec(0, 1)
  with pytest.raises(ValueError):
    dataclasses.replace(LearnerConfig(), algo="td3").validate()
