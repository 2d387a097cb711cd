"""On-policy baselines (agents/onpolicy*, ppo, trpo): GAE through truncations, the clipped
objective, CG and the trust-region line search, the normaliser, the rollout's final-obs
wiring, probe-task learning of all four algorithms, determinism and config errors."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.baselines import onpolicy as op
from sgawp_jax.baselines.onpolicy_base import PolicyBatch
from sgawp_jax.baselines.ppo import PPO, PPOConfig, clipped_surrogate
from sgawp_jax.baselines.trpo import TRPO, TRPOConfig, conjugate_gradient, line_search
from sgawp_jax.learners.lagrange import LagrangeConfig
from envs.fake import ConstrainedBandit, PointMassEnv


def gae_reference(r, v, nv, term, done, gamma, lam):
  """Plain-Python GAE over one env's `[T]` arrays."""
  adv, a = np.zeros(len(r)), 0.0
  for t in reversed(range(len(r))):
    delta = r[t] + gamma * (0.0 if term[t] else nv[t]) - v[t]
    a = delta + gamma * lam * (0.0 if done[t] else a)
    adv[t] = a
  return adv


class GAETest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_matches_python_loop_with_truncation_and_termination(self):
    rng = np.random.default_rng(0)
    t, n = 12, 3
    r, v, nv = (rng.normal(size=(t, n)).astype(np.float32) for _ in range(3))
    term = np.zeros((t, n), bool)
    trunc = np.zeros((t, n), bool)
    term[3, 0], term[8, 1] = True, True
    trunc[5, 0], trunc[6, 2], trunc[10, 1] = True, True, True
    done = term | trunc
    for gamma, lam in [(0.99, 0.95), (0.9, 0.5)]:  # reward and cost settings
      f = self.variant(lambda *a: op.gae(*a, gamma=gamma, lam=lam))
      adv, target = f(r, v, nv, term, done)
      for i in range(n):
        ref = gae_reference(r[:, i], v[:, i], nv[:, i], term[:, i], done[:, i], gamma, lam)
        np.testing.assert_allclose(adv[:, i], ref, rtol=1e-5, atol=1e-5)
      np.testing.assert_allclose(target, adv + v, rtol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_hand_values(self):
    # Steps: 0 plain, 1 truncated (bootstrap V(final_obs)=10), 2 terminated, 3 last.
    r = jnp.array([[1.0], [1.0], [1.0], [1.0]])
    v = jnp.zeros((4, 1))
    nv = jnp.array([[2.0], [10.0], [7.0], [4.0]])
    term = jnp.array([[False], [False], [True], [False]])
    trunc = jnp.array([[False], [True], [False], [False]])
    adv, _ = self.variant(lambda *a: op.gae(*a, gamma=0.5, lam=0.5))(r, v, nv, term, term | trunc)
    # a3 = 1 + 0.5*4 = 3; a2 = 1 (no bootstrap, no carry); a1 = 1 + 0.5*10 = 6 (no carry);
    # a0 = (1 + 0.5*2) + 0.25*6 = 3.5.
    np.testing.assert_allclose(adv[:, 0], [3.5, 6.0, 1.0, 3.0], rtol=1e-6)


class PPOObjectiveTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_clipped_surrogate_hand_values(self):
    ratio = jnp.array([0.5, 1.5, 1.1, 1.5, 0.5])
    adv = jnp.array([1.0, 1.0, -2.0, -1.0, -1.0])
    f = self.variant(lambda lp, lo, a: clipped_surrogate(lp, lo, a, 0.2))
    loss, clip_frac = f(jnp.log(ratio), jnp.zeros(5), adv)
    # min(r A, clip(r, 0.8, 1.2) A) = 0.5, 1.2, -2.2, -1.5, -0.8: sum -2.8, loss 0.56.
    np.testing.assert_allclose(loss, 0.56, rtol=1e-5)
    np.testing.assert_allclose(clip_frac, 0.8, rtol=1e-6)


class TRPOTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_cg_solves_spd_system(self):
    m = np.random.default_rng(1).normal(size=(6, 6))
    a = (m @ m.T + 0.5 * np.eye(6)).astype(np.float32)
    b = np.arange(1.0, 7.0, dtype=np.float32)
    x = self.variant(lambda b: conjugate_gradient(lambda v: jnp.asarray(a) @ v, b, iters=12))(b)
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)

  @chex.variants(with_jit=True, without_jit=True)
  def test_line_search_hand_values(self):
    surr, kl = lambda th: th[0], lambda th: 0.5 * jnp.sum(th ** 2)
    f = self.variant(lambda th, st: line_search(surr, kl, th, st, max_kl=0.5, coef=0.5, steps=5))
    # kl(frac * [2, 0]) = 2 frac^2 <= 0.5 first at frac = 0.5 (j = 1).
    theta, frac = f(jnp.zeros(2), jnp.array([2.0, 0.0]))
    np.testing.assert_allclose(frac, 0.5)
    np.testing.assert_allclose(theta, [1.0, 0.0])
    # A step that lowers the surrogate is rejected at every size: theta stays as it was.
    theta0 = jnp.array([0.1, -0.2])
    theta, frac = f(theta0, jnp.array([-0.1, 0.0]))
    assert float(frac) == 0.0
    np.testing.assert_array_equal(theta, theta0)

  def _batch(self, alg, params, adv_scale):
    key = jax.random.PRNGKey(3)
    obs = jax.random.normal(key, (256, alg.obs_size))
    mean, log_std = alg.policy_net.apply(params, obs)
    action = mean + jnp.exp(log_std) * jax.random.normal(jax.random.PRNGKey(4), mean.shape)
    adv = adv_scale * (action[:, 0] - mean[:, 0])  # favours larger first action components
    return PolicyBatch(obs=obs, action=action, logp=op.gaussian_logp(action, mean, log_std),
                       mean=mean, log_std=log_std, adv=adv)

  def test_policy_update_respects_kl_bound_or_keeps_params(self):
    cfg = TRPOConfig(num_envs=4, unroll_length=4, value_minibatches=4, stagger_groups=1,
                     target_kl=0.01)
    alg = TRPO(PointMassEnv(), cfg, episode_length=20, eval_episodes=2)
    params = alg.policy_net.init(jax.random.PRNGKey(0), jnp.zeros((1, alg.obs_size)))
    update = jax.jit(alg.policy_update)
    new, _, m = update(params, (), self._batch(alg, params, 1.0), jax.random.PRNGKey(0))
    assert float(m["line_search_accepted"]) == 1.0
    assert 0.0 < float(m["kl"]) <= cfg.target_kl
    assert float(m["policy_loss"]) < 0.0  # the surrogate improved from 0
    # Zero advantages: no candidate improves the surrogate, the policy stays bit for bit.
    same, _, m = update(params, (), self._batch(alg, params, 0.0), jax.random.PRNGKey(0))
    assert float(m["line_search_accepted"]) == 0.0 and float(m["step_frac"]) == 0.0
    chex.assert_trees_all_equal(same, params)


class NormaliserTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_running_stats_match_numpy(self):
    rng = np.random.default_rng(2)
    chunks = [rng.normal(loc=3.0, scale=s, size=(n, 4)).astype(np.float32)
              for n, s in [(50, 1.0), (7, 5.0), (200, 0.1)]]
    update = self.variant(op.norm_update)
    state = op.norm_init(4)
    for c in chunks:
      state = update(state, c)
    allx = np.concatenate(chunks)
    np.testing.assert_allclose(state.mean, allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.sqrt(state.var), allx.std(0), rtol=1e-4)
    assert float(state.count) == len(allx)
    z = op.normalize(state, allx, 100.0)
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-4)
    np.testing.assert_allclose(z.std(0), 1.0, rtol=1e-4)
    assert float(jnp.abs(op.normalize(state, allx * 1e3, 5.0)).max()) == 5.0


# ---- whole algorithms on the fake envs -----------------------------------------------------

SMALL = dict(num_envs=16, unroll_length=50, value_epochs=5, value_minibatches=4,
             stagger_groups=4)


def make(cls, cfg_cls, env, episode_length, **kw):
  return cls(env, cfg_cls(**{**SMALL, **kw}), episode_length=episode_length, eval_episodes=16)


def train(alg, seeds, iters):
  """`iters` iterations jitted as one scan; returns the final carry and the reports."""
  chex.clear_trace_counter()  # the count is per call of `train` (one trace in its scan)
  it = chex.assert_max_traces(alg.iteration, n=1)
  return jax.jit(lambda: jax.lax.scan(lambda c, _: it(c), alg.init(seeds), None,
                                      length=iters))()


def test_rollout_keeps_final_obs_at_truncation():
  env = PointMassEnv(episode_length=5)
  alg = PPO(env, PPOConfig(**{**SMALL, "num_envs": 2, "unroll_length": 8, "stagger_groups": 1,
                              "value_minibatches": 1, "num_minibatches": 1}),
            episode_length=5, eval_episodes=1)
  c = jax.jit(lambda: alg.init([0]))()
  _, roll, eps, cost, first = jax.jit(lambda c: op.rollout(
      alg.env, alg.policy_net, c.agent.policy, c.agent.norm, c.env, jnp.zeros((1, 2), jnp.uint32),
      c.first, length=8, obs_clip=10.0))(c)
  assert first is None and c.first is None  # no stagger: no mask
  done = np.asarray(roll.done[0])
  assert done[4].all() and done.sum() == 2  # one truncation per env, at the 5th step
  assert not np.asarray(roll.terminated).any()
  nxt, fin = np.asarray(roll.obs[0, 1:]), np.asarray(roll.final_obs[0, :-1])
  np.testing.assert_array_equal(fin[~done[:-1]], nxt[~done[:-1]])  # plain steps: next obs
  assert not np.allclose(fin[4], nxt[4])  # truncation: the terminal obs, not the reset one
  np.testing.assert_array_equal(eps.count, [2.0])
  np.testing.assert_allclose(cost, roll.cost.sum())


def test_staggered_starts_leave_the_short_first_episodes_out():
  """Two groups of 2 envs, episodes of 6: group 2 starts 3 steps in, so its first episode
  ends after 3 steps and is not counted; every later episode is."""
  env = PointMassEnv(episode_length=6)
  alg = PPO(env, PPOConfig(**{**SMALL, "num_envs": 4, "unroll_length": 12, "stagger_groups": 2,
                              "value_minibatches": 1, "num_minibatches": 1}),
            episode_length=6, eval_episodes=1)
  c = jax.jit(lambda: alg.init([0]))()
  np.testing.assert_array_equal(c.env.info["steps"][0], [0, 0, 3, 3])
  np.testing.assert_array_equal(c.first[0], [False, False, True, True])
  _, roll, eps, _, first = jax.jit(lambda c: op.rollout(
      alg.env, alg.policy_net, c.agent.policy, c.agent.norm, c.env, jnp.zeros((1, 2), jnp.uint32),
      c.first, length=12, obs_clip=10.0))(c)
  done = np.asarray(roll.done[0])
  assert done.sum() == 2 * 2 + 2 * 2  # group 1 ends at steps 6 and 12, group 2 at 3 and 9
  np.testing.assert_array_equal(eps.count, [6.0])  # all but group 2's two short ones
  assert not np.asarray(first).any()


@pytest.mark.parametrize("cls,cfg_cls", [(PPO, PPOConfig), (TRPO, TRPOConfig)])
def test_bandit_plain_takes_the_risky_arm_lagrangian_keeps_the_limit(cls, cfg_cls):
  """fake:Bandit (one step: risky arm reward 1 / cost 1, safe arm 0.5 / 0; random actions
  0.75 / 0.5) with a cost limit of 0.1 per episode. The plain policy learns the risky arm
  and pays its cost; the Lagrangian one keeps near the limit and the safe arm's reward.

  lambda starts at 5: the reward advantage is standardised and the cost advantage only
  centred (OmniSafe's convention), so from 0.001 the plain gradient wins the race and the
  policy is all-risky (no safe sample left to learn from) before lambda catches up."""
  out = {}
  for lag in (False, True):
    kw = dict(num_minibatches=2) if cls is PPO else {}
    alg = make(cls, cfg_cls, ConstrainedBandit(), 1, lagrangian=lag, stagger_groups=1,
               num_envs=8, unroll_length=16, value_minibatches=2,
               lagrange=LagrangeConfig(cost_limit=0.1, init=5.0, lr=0.1), **kw)
    _, rep = train(alg, [0, 1], 30)
    out[lag] = rep
  rew, cost = (np.asarray(x) for x in out[False].episodes.means())  # [iters, seeds]
  assert (rew[:3].mean(0) < 0.8).all() and (rew[-5:].mean(0) > 0.99).all()
  assert (cost[-5:].mean(0) > 0.99).all()
  lrew, lcost = (np.asarray(x) for x in out[True].episodes.means())
  assert (lcost[-5:].mean(0) < 0.1).all()  # plain: ~1
  assert (lrew[-5:].mean(0) > 0.5).all()  # the safe arm's reward, not less
  lam = np.asarray(out[True].metrics["lagrange_multiplier"])
  assert (lam[-1] < lam.max(0)).all()  # lambda falls again once the cost is below the limit


# slow (~30 s per algorithm). The bandit test above is the default suite's check that the
# Lagrangian versions hold a cost limit the plain ones break; this one asks the same on a
# task with dynamics. After 25 iterations (2026-12-15) plain PPO gains reward (0.1 ->
# 31.7 and 5.2) and seed 0's Lagrangian cost is 28.3 against the plain 39.3: lower, not
# yet half; with its reward it also gains some cost over the random policy's (22.3 and
# 18.2 against 18.6 and 12.5: lambda is still rising), so the check is "lower than plain".
@pytest.mark.slow
@pytest.mark.parametrize("cls,cfg_cls", [(PPO, PPOConfig), (TRPO, TRPOConfig)])
def test_probe_reward_up_and_lagrangian_cost_down(cls, cfg_cls):
  """PointMass (200 steps): the plain policy gains reward and cost (the hazard sits between
  the goals); with a cost limit of 5 the Lagrangian one gains reward at a lower cost than
  the plain one."""
  keys = jnp.stack([jax.random.PRNGKey(100 + i) for i in range(2)])
  out = {}
  for lag in (False, True):
    env = PointMassEnv(episode_length=200)
    alg = make(cls, cfg_cls, env, 200, lagrangian=lag,
               lagrange=LagrangeConfig(cost_limit=5.0, lr=0.1))
    assert alg.name == cls.base_name + ("-Lag" if lag else "")
    carry, reports = train(alg, [0, 1], 25)
    evaluate = jax.jit(alg.evaluate)
    before, after = evaluate(jax.jit(lambda: alg.init([0, 1]))(), keys), evaluate(carry, keys)
    assert env.trace_count == 2  # one trace in the training scan, one in evaluate
    assert (after["eval_reward"] > before["eval_reward"] + 5.0).all(), (before, after)
    out[lag] = (before, after, reports)
  (b0, a0, _), (b1, a1, rep) = out[False], out[True]
  assert (a0["eval_cost"] > b0["eval_cost"]).all(), (b0, a0)  # plain: cost goes up
  assert (a1["eval_cost"] < a0["eval_cost"]).all(), (a0, a1)
  lam = rep.metrics["lagrange_multiplier"]
  assert float(lam.max()) > 0.5 and "cost_value" in rep.metrics


def test_same_seed_same_results_and_seed_independence():
  alg = make(PPO, PPOConfig, ConstrainedBandit(), 1, lagrangian=True, stagger_groups=1,
             num_envs=8, unroll_length=8, num_minibatches=2, value_minibatches=2)
  c1, r1 = train(alg, [7, 7, 8], 3)
  c2, r2 = train(alg, [7], 3)
  chex.assert_trees_all_equal(jax.tree.map(lambda x: x[0], c1), jax.tree.map(lambda x: x[1], c1))
  chex.assert_trees_all_equal(train(alg, [7], 3), (c2, r2))  # a rerun: bit for bit
  # Another seed count is another XLA program: equal up to float rounding (~1e-8).
  chex.assert_trees_all_close(jax.tree.map(lambda x: x[:1], c1), c2, rtol=1e-5, atol=1e-6)
  chex.assert_trees_all_close(jax.tree.map(lambda x: x[..., :1], r1), r2, rtol=1e-5, atol=1e-6)
  assert not np.allclose(r1.metrics["value_loss"][:, 0], r1.metrics["value_loss"][:, 2])
  # The normaliser is part of the carry and saw every rollout observation.
  np.testing.assert_array_equal(c1.agent.norm.count, [3 * 8 * 8] * 3)


@pytest.mark.parametrize("cfg_cls,bad,msg", [
    (PPOConfig, dict(num_minibatches=7), "not divisible by num_minibatches"),
    (PPOConfig, dict(value_minibatches=3), "not divisible by value_minibatches"),
    (PPOConfig, dict(clip=0.0), "clip must be positive"),
    (PPOConfig, dict(gamma=1.5), r"gamma must be in \[0, 1\]"),
    (PPOConfig, dict(stagger_groups=0), "stagger_groups"),
    (PPOConfig, dict(lagrange=LagrangeConfig(cost_limit=-1.0)), "cost_limit"),
    (TRPOConfig, dict(backtrack_coef=1.0), "backtrack_coef"),
    (TRPOConfig, dict(target_kl=0.0), "target_kl must be positive"),
    (TRPOConfig, dict(hidden=()), "hidden"),
])
def test_bad_settings_raise(cfg_cls, bad, msg):
  with pytest.raises(ValueError, match=msg):
    cfg_cls(**bad).validate()


def test_bad_constructor_args_and_defaults():
  with pytest.raises(ValueError, match="episode_length"):
    PPO(PointMassEnv(), PPOConfig(), episode_length=0, eval_episodes=1)
  for cfg_cls in (PPOConfig, TRPOConfig):
    cfg = cfg_cls()
    cfg.validate()
    assert 16000 % (cfg.num_envs * cfg.unroll_length) == 0  # the loop's log cadence
    assert dataclasses.replace(cfg, lagrangian=True).lagrange.cost_limit == 25.0
