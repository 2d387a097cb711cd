"""Exact values for the math the learning probes cannot see: the Polyak target update,
termination vs truncation row by row against separate target networks, the threshold and
the buffer filter end to end through SGAWP's iteration, and the intrinsic reward's path
into both learners' batches. Each test fails when its formula is broken (e.g. `tau`
swapped with `1 - tau`, a bootstrap on termination, the online critic in the target)."""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax import learners
from sgawp_jax.learners import buffer as buf
from sgawp_jax.learners.config import LearnerConfig
from sgawp_jax.learners.networks import sample_tanh_gaussian
from sgawp_jax.sgawp import curiosity as icm
from sgawp_jax.sgawp.threshold import three_point_threshold
from sgawp_jax.training import registry

SPEC = learners.Spec(obs_size=3, action_size=2)
B = 6


def _batch(key):
  """Six distinct rows: terminated rows 1 and 4, truncated rows 2 and 5."""
  ks = jax.random.split(key, 5)
  return buf.Transition(
      obs=jax.random.normal(ks[0], (B, 3)), action=jax.random.uniform(ks[1], (B, 2), minval=-1),
      reward=jax.random.normal(ks[2], (B,)), cost=jnp.array([0., 1., 0., 1., 0., 1.]),
      next_obs=jax.random.normal(ks[4], (B, 3)),
      terminated=jnp.array([False, True, False, False, True, False]),
      truncated=jnp.array([False, False, True, False, False, True]),
      policy=jnp.zeros((B,), jnp.int8))


def _moved(tree, key, scale=0.3):
  """`tree` plus noise: targets that differ from the online networks."""
  leaves, treedef = jax.tree.flatten(tree)
  ks = jax.random.split(key, len(leaves))
  return jax.tree.unflatten(treedef, [x + scale * jax.random.normal(k, x.shape)
                                      for x, k in zip(leaves, ks)])


def _learner(algo, cost_critic=False, **kw):
  cfg = LearnerConfig(algo=algo, hidden=(8, 8), gamma=0.9, tau=0.3, **kw)
  st = learners.get(algo).init(jax.random.PRNGKey(0), SPEC, cfg, cost_critic=cost_critic)
  moved = {"target_critic_params": _moved(st.target_critic_params, jax.random.PRNGKey(5))}
  if algo == "ddpg":
    moved["target_actor_params"] = _moved(st.target_actor_params, jax.random.PRNGKey(6))
  if cost_critic:
    moved["target_cost_critic_params"] = _moved(st.target_cost_critic_params,
                                                jax.random.PRNGKey(7))
  return st.replace(**moved)


def _close(a, b, rtol=1e-5, atol=1e-6):
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


TARGETS = {"sac": [("target_critic_params", "critic_params")],
           "ddpg": [("target_critic_params", "critic_params"),
                    ("target_actor_params", "actor_params")]}


class PolyakTest(chex.TestCase):
  """`target' = (1 - tau) * target + tau * online'` with tau = 0.3, from separate targets."""

  @chex.variants(with_jit=True, without_jit=True)
  def test_targets_move_tau_toward_the_updated_online_networks(self):
    for algo in ("sac", "ddpg"):
      for cost_critic in (False, True):
        st = _learner(algo, cost_critic)
        new, _ = self.variant(learners.get(algo).update)(st, _batch(jax.random.PRNGKey(1)),
                                                         jax.random.PRNGKey(2))
        pairs = TARGETS[algo] + ([("target_cost_critic_params", "cost_critic_params")]
                                 if cost_critic else [])
        for target, online in pairs:
          want = jax.tree.map(lambda t, o: 0.7 * t + 0.3 * o, getattr(st, target),
                              getattr(new, online))
          _close(getattr(new, target), want)
          # Not trivially equal: the target really is a mix, neither end.
          assert not np.allclose(jax.tree.leaves(getattr(new, target))[0],
                                 jax.tree.leaves(getattr(new, online))[0])

  @chex.variants(with_jit=True, without_jit=True)
  def test_delayed_targets_move_on_every_second_update_only(self):
    for algo in ("sac", "ddpg"):
      st = _learner(algo, policy_delay=2)
      up = self.variant(learners.get(algo).update)
      one, _ = up(st, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
      _close(one.target_critic_params, st.target_critic_params, rtol=0, atol=0)
      two, _ = up(one, _batch(jax.random.PRNGKey(3)), jax.random.PRNGKey(4))
      _close(two.target_critic_params,
             jax.tree.map(lambda t, o: 0.7 * t + 0.3 * o, one.target_critic_params,
                          two.critic_params))


def _next_value(algo, st, b, key):
  """`V'(s')` of each row from the *target* networks (the same key as critic_loss)."""
  mod = learners.get(algo)
  actor, critic = mod._nets(st.config, SPEC)
  if algo == "ddpg":
    a = actor.apply(st.target_actor_params, b.next_obs)
    return critic.apply(st.target_critic_params, b.next_obs, a).min(0)
  mean, log_std = actor.apply(st.actor_params, b.next_obs)
  a, logp = sample_tanh_gaussian(mean, log_std, key)
  return critic.apply(st.target_critic_params, b.next_obs, a).min(0) - jnp.exp(st.log_alpha) * logp


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
@pytest.mark.parametrize("conservative", [False, True])
def test_td_targets_row_by_row(algo, conservative):
  """y_i = r_i - k c_i + gamma (1 - terminated_i) V'(s'_i): a truncated row bootstraps, a
  terminated one does not; checked on the loss, which weighs every row (a mean target
  could hide two rows swapped)."""
  mod = learners.get(algo)
  st = _learner(algo, conservative=conservative)
  b, key = _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2)
  v = _next_value(algo, st, b, key)
  k = 1.0 if conservative else 0.0
  y = b.reward - k * b.cost + 0.9 * (1.0 - b.terminated.astype(jnp.float32)) * v
  _, critic = mod._nets(st.config, SPEC)
  q = critic.apply(st.critic_params, b.obs, b.action)  # [n critics, B]
  want = jnp.mean((q - y[None]) ** 2, axis=-1).sum()
  loss, aux = mod.critic_loss(st.critic_params, st, b, key)
  np.testing.assert_allclose(loss, want, rtol=1e-5)
  np.testing.assert_allclose(aux["target"], y.mean(), rtol=1e-5)
  # Rows 1, 4 (terminated) carry no bootstrap; 2, 5 (truncated) do.
  assert np.all(np.abs(np.asarray(v)[[2, 5]]) > 1e-4)


# ---- SGAWP end to end: threshold and buffer filter ------------------------------------------

def _sgawp(**kw):
  spec = registry.get("sgawp")
  cfg = spec.default()
  cfg = dataclasses.replace(
      cfg, num_envs=4, learning_starts=0,
      buffer=dataclasses.replace(cfg.buffer, capacity=4096),
      threshold=dataclasses.replace(cfg.threshold, enabled=True, k_episodes=3,
                                    all_episodes=True),
      task=dataclasses.replace(cfg.task, hidden=(8,)),
      safety=dataclasses.replace(cfg.safety, hidden=(8,)), **kw)
  from envs.fake import make_fake  # pylint: disable=g-import-not-at-top
  return spec.build(make_fake("fake:PointMass"), cfg, episode_length=3, eval_episodes=1), cfg


def test_threshold_and_buffer_count_follow_the_safety_envs_rewards_exactly():
  """20 random-action iterations of 4 + 4 envs with 3-step episodes: the threshold is
  the three-point formula over the minima of the safety envs' finished episodes (every
  one counted, an update once 3 are pending), and the buffer holds every task
  transition plus the safety transitions whose reward was >= the threshold in force."""
  alg, cfg = _sgawp()
  n = cfg.num_envs
  carry = alg.init([0])
  step = jax.jit(lambda c: alg.iteration(c, warmup=True)[0])
  threshold, running, pending, stored, updates = -np.inf, np.full(n, np.inf), [], 0, 0
  for _ in range(20):
    carry = step(carry)
    r = np.asarray(carry.env.reward[0, n:], np.float64)
    done = np.asarray(carry.env.done[0, n:])
    stored += n + int((r >= threshold).sum())
    running = np.minimum(running, r)
    pending += list(running[done])
    running[done] = np.inf
    if len(pending) >= 3:
      threshold = float(three_point_threshold(jnp.asarray(pending)))
      pending, updates = [], updates + 1
    got = carry.agent.threshold
    np.testing.assert_allclose(float(got.value[0]), threshold, rtol=1e-6)
    assert int(got.updates[0]) == updates and int(carry.agent.buffer.size[0]) == stored
  assert updates >= 4 and stored < 20 * 2 * n  # the filter dropped some safety transitions


# ---- the intrinsic reward's path into the learners' batches --------------------------------

@pytest.mark.parametrize("safety_reward", [False, True])
def test_intrinsic_reward_enters_each_learners_batch_exactly(safety_reward, monkeypatch):
  """The task learner learns from `r + r_int` of its batch; the safety learner from `r`,
  or `r + r_int` with `curiosity.safety_reward`; r_int from the ICM before its update."""
  cur_cfg = dataclasses.replace(registry.get("sgawp").default().curiosity,
                                safety_reward=safety_reward)
  alg, cfg = _sgawp(updates_per_iter=1, curiosity=cur_cfg)
  carry = alg.init([0])
  step = jax.jit(lambda c: alg.iteration(c, warmup=True)[0])
  for _ in range(12):
    carry = step(carry)
  agent = jax.tree.map(lambda x: x[0], carry.agent)
  # The ICM needs one update before it gives a reward (its running mean starts empty).
  cur, _ = icm.update(agent.curiosity, buf.sample(agent.buffer, jax.random.PRNGKey(9), 64))
  agent = agent.replace(curiosity=cur)
  weights = lambda x: jnp.sum(x * jnp.arange(1, x.shape[0] + 1))  # order-sensitive

  seen = {}
  for name, mod_attr in (("task", "task_learner"), ("safety", "safety_learner")):
    real = getattr(alg, mod_attr)

    class Spy:  # forwards everything, records the batch's reward as a metric
      def __getattr__(self, a, real=real):
        return getattr(real, a)

      def update(self, state, batch, key, *a, real=real, **kw):
        new, m = real.update(state, batch, key, *a, **kw)
        return new, {**m, "seen": weights(batch.reward)}

    monkeypatch.setattr(alg, mod_attr, Spy())
  key = jax.random.PRNGKey(3)
  _, m = alg._learn(agent, key)
  # The same keys `_learn` draws.
  k = jax.random.split(key, 1)[0]
  k_bt, k_bs, _, _ = jax.random.split(k, 4)
  bt = buf.sample(agent.buffer, k_bt, cfg.task.batch_size)
  bs = buf.sample(agent.buffer, k_bs, cfg.safety.batch_size)
  r_int_t, r_int_s = icm.intrinsic_reward(cur, bt), icm.intrinsic_reward(cur, bs)
  assert float(jnp.abs(r_int_t).max()) > 1e-3  # the check below is not about zeros
  seen["task"], seen["safety"] = float(m["task/seen"]), float(m["safety/seen"])
  np.testing.assert_allclose(seen["task"], weights(bt.reward + r_int_t), rtol=1e-5)
  want_s = bs.reward + r_int_s if safety_reward else bs.reward
  np.testing.assert_allclose(seen["safety"], weights(want_s), rtol=1e-5)
