"""How the safety policy behaves and what reward it learns from:
`SGAWPConfig.safety_deterministic` (the safety envs run the evaluated,
deterministic policy), `CuriosityConfig.safety_reward` (curiosity for the task policy
only) and `SGAWPConfig.safety_guided` (the guide term toward the task policy's action)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.training import loop
from sgawp_jax.sgawp.config import ThresholdConfig

from test_sgawp_safe import tiny

N = 2  # envs per policy in `tiny`


def _sgawp(curiosity=None, safety=None, **overrides):
  """`tiny("safe")` with `overrides`; `curiosity` / `safety`: dicts of fields to change in
  those sub-configs. Tests asking for the same config share one jitted iteration (tracing
  it is most of each test's time)."""
  # Without the threshold every safety transition is stored, at slots [N, 2N).
  cfg = tiny("safe", threshold=ThresholdConfig(enabled=False), **overrides)
  cfg = dataclasses.replace(
      cfg, curiosity=dataclasses.replace(cfg.curiosity, **(curiosity or {})),
      safety=dataclasses.replace(cfg.safety, **(safety or {})))
  return _built(cfg)


@functools.lru_cache(maxsize=None)
def _built(cfg):
  from sgawp_jax.sgawp.agent import SGAWP
  sg = SGAWP(loop.make_env("fake:PointMass"), cfg, episode_length=20, eval_episodes=1)
  return sg, jax.jit(sg.iteration), jax.jit(lambda: sg.init([0]))()


def _same(a, b) -> bool:
  """Two pytrees bit-identical leaf by leaf."""
  return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _stored_actions(it, carry, key_seed):
  """Task and safety actions `[N, A]` of one learning iteration from `carry`, the agent's
  RNG replaced by `key_seed`'s."""
  agent = carry.agent.replace(key=jax.random.PRNGKey(key_seed)[None])
  out, _ = it(carry.replace(agent=agent))
  a = out.agent.buffer.data.action[0]
  return np.asarray(a[:N]), np.asarray(a[N:2 * N])


@pytest.mark.parametrize("deterministic", [True, False])
def test_safety_envs_act_with_the_deterministic_action_only_when_asked(deterministic):
  sg, it, carry = _sgawp(safety_deterministic=deterministic)
  task1, safe1 = _stored_actions(it, carry, 1)
  task2, safe2 = _stored_actions(it, carry, 2)
  agent0 = jax.tree.map(lambda x: x[0], carry.agent)
  obs = jax.tree.map(lambda x: x[0, N:], carry.env).obs
  mean = np.asarray(sg.safety_learner.act(agent0.safety, obs, None, True))
  assert not np.allclose(task1, task2)  # the task policy explores either way
  if deterministic:
    np.testing.assert_allclose(safe1, mean, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(safe1, safe2)
  else:
    assert not np.allclose(safe1, safe2)
    assert not np.allclose(safe1, mean)


def test_warmup_stays_uniform_with_a_deterministic_safety_policy():
  sg, _, carry = _sgawp(safety_deterministic=True)
  out, _ = jax.jit(lambda c: sg.iteration(c, warmup=True))(carry)
  a = np.asarray(out.agent.buffer.data.action[0, N:2 * N])
  agent0 = jax.tree.map(lambda x: x[0], carry.agent)
  obs = jax.tree.map(lambda x: x[0, N:], carry.env).obs
  assert not np.allclose(a, np.asarray(sg.safety_learner.act(agent0.safety, obs, None, True)))


@pytest.mark.parametrize("safety_reward", [True, False])
def test_the_intrinsic_reward_reaches_the_safety_learner_only_when_asked(safety_reward):
  """Same seed, same batches, two ICMs (one with every weight scaled 3x, so another
  intrinsic reward): that changes the safety learner's update only if the safety learner
  gets the intrinsic reward (the task learner's always). Unnormalised, so the first
  iteration already has an intrinsic reward; one program for both ICMs."""
  _, it, carry = _sgawp(curiosity=dict(normalize=False, safety_reward=safety_reward))
  cur = carry.agent.curiosity
  loud = cur.replace(params=jax.tree.map(lambda x: 3.0 * x, cur.params))
  runs = [it(carry.replace(agent=carry.agent.replace(curiosity=c)))[0].agent
          for c in (cur, loud)]
  assert not _same(runs[0].task.critic_params, runs[1].task.critic_params)
  assert _same(runs[0].safety, runs[1].safety) is (not safety_reward)


# ---- the guide term (SGAWPConfig.safety_guided) ----------------------------------------

@pytest.mark.parametrize("jit", [True, False])
def test_guide_loss_is_the_weighted_mean_squared_distance(jit):
  from sgawp_jax.learners import common
  f = jax.jit(common.guide_loss, static_argnums=2) if jit else common.guide_loss
  a = jnp.array([[0.0, 1.0], [0.5, -0.5]])
  g = jnp.array([[1.0, 1.0], [0.5, 0.5]])
  np.testing.assert_allclose(f(a, g, 0.3), 0.3 * (1.0 + 1.0) / 2, rtol=1e-6)
  # No gradient reaches the guide.
  np.testing.assert_array_equal(jax.grad(lambda gg: f(a, gg, 0.3))(g), np.zeros((2, 2)))


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_actor_loss_adds_the_guide_term_at_the_deterministic_action(algo):
  from sgawp_jax.learners import Spec, common, get
  from sgawp_jax.learners.config import LearnerConfig
  mod = get(algo)
  cfg = LearnerConfig(algo=algo, hidden=(8,), guide_weight=0.7)
  st = mod.init(jax.random.PRNGKey(0), Spec(3, 2), cfg)
  obs = jax.random.normal(jax.random.PRNGKey(1), (5, 3))
  guide = jnp.full((5, 2), 0.25)
  extra = (jax.random.PRNGKey(2),) if algo == "sac" else ()
  loss = lambda g: mod.actor_loss(st.actor_params, st, st.critic_params, obs, *extra,
                                  None, 0.0, g)[0]
  mu = mod.act(st, obs, None, True)
  np.testing.assert_allclose(loss(guide) - loss(None), common.guide_loss(mu, guide, 0.7),
                             rtol=1e-5, atol=1e-7)


def test_guided_safety_learner_moves_toward_the_task_policy():
  """One update with a large guide weight brings the safety actor's deterministic action
  closer to the task policy's on the batch; a guided config needs a weight."""
  with pytest.raises(ValueError, match="guide_weight"):
    dataclasses.replace(tiny("safe"), safety_guided=True).validate()
  sg, it, carry = _sgawp(safety_guided=True, safety=dict(guide_weight=100.0, actor_lr=1e-2))
  out, _ = it(carry)
  ag0, ag1 = (jax.tree.map(lambda x: x[0], c.agent) for c in (carry, out))
  obs = ag1.buffer.data.obs[:2 * N]
  task = sg.task_learner.act(ag0.task, obs, None, True)
  dist = lambda ag: float(jnp.mean(jnp.sum(
      (sg.safety_learner.act(ag.safety, obs, None, True) - task) ** 2, -1)))
  assert dist(ag1) < 0.5 * dist(ag0)


# ---- the task critic as the safety actor's reward term (safety_task_critic) -------------

@pytest.mark.parametrize("algo", ["sac", "ddpg"])
@pytest.mark.parametrize("jit", [True, False])
def test_actor_loss_takes_the_given_reward_critic_in_place_of_its_own(algo, jit):
  from sgawp_jax.learners import Spec, get
  from sgawp_jax.learners.config import LearnerConfig
  mod = get(algo)
  st = mod.init(jax.random.PRNGKey(0), Spec(3, 2), LearnerConfig(algo=algo, hidden=(8,)))
  obs = jax.random.normal(jax.random.PRNGKey(1), (5, 3))
  extra = (jax.random.PRNGKey(2),) if algo == "sac" else ()

  def loss(critic_params, reward_q):
    f = lambda cp: mod.actor_loss(st.actor_params, st, cp, obs, *extra, None, 0.0, None,
                                  reward_q)[0]
    return (jax.jit(f) if jit else f)(critic_params)

  own = lambda o, a: mod.q_value(st, o, a)
  np.testing.assert_allclose(loss(st.critic_params, own), loss(st.critic_params, None),
                             rtol=1e-6)
  # With a given critic the learner's own critic is not read at all ...
  other = jax.tree.map(lambda x: x + 1.0, st.critic_params)
  lin = lambda o, a: 3.0 * a.sum(-1)
  assert float(loss(other, lin)) == float(loss(st.critic_params, lin))
  # ... and the given critic enters exactly: a constant shift moves the loss by -shift.
  np.testing.assert_allclose(loss(other, lambda o, a: lin(o, a) + 5.0) - loss(other, lin), -5.0,
                             rtol=1e-5)
  if algo == "ddpg":
    mu = mod.act(st, obs, None, True)
    np.testing.assert_allclose(loss(other, lin), -3.0 * mu.sum(-1).mean(), rtol=1e-5)


@pytest.mark.parametrize("task_critic", [True, False])
def test_the_safety_actor_reads_the_task_critic_only_when_asked(task_critic):
  """With `safety_task_critic` the safety actor's step does not depend on the safety
  learner's own reward critic (bit-identical after perturbing it); without it, it does."""
  with pytest.raises(ValueError, match="safety_task_critic needs safety_lagrangian"):
    dataclasses.replace(tiny("paper"), safety_task_critic=True).validate()
  sg, it, carry = _sgawp(safety_task_critic=task_critic)
  carry, _ = it(carry)  # two learning iterations first: trained critics, a fuller buffer
  carry, _ = it(carry)
  moved = carry.replace(agent=carry.agent.replace(safety=carry.agent.safety.replace(
      critic_params=jax.tree.map(lambda x: x * 1.5, carry.agent.safety.critic_params))))
  a, b = (it(c)[0].agent.safety.actor_params for c in (carry, moved))
  assert _same(a, b) == task_critic
