"""Off-policy baselines (`sgawp_jax.baselines.offpolicy`) and the learners' cost critic: the
cost TD target, bit-identical plain learners, the `Q_r - lambda Q_c` actor objective, the
cost window, the contract, determinism, bad settings, and constrained-bandit probes."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners import buffer as buf
from sgawp_jax import learners
from sgawp_jax.learners.lagrange import CostWindow
from sgawp_jax.baselines.offpolicy import OffPolicy, OffPolicyConfig, default_learner
from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.learners.lagrange import LagrangeConfig
from sgawp_jax.learners import common
from envs.fake import ConstrainedBandit, make_fake

SPEC = learners.Spec(obs_size=3, action_size=2)


def _batch(key, b=32, terminated=None):
  ks = jax.random.split(key, 5)
  term = jnp.arange(b) % 5 == 0 if terminated is None else jnp.full((b,), terminated)
  return buf.Transition(
      obs=jax.random.normal(ks[0], (b, 3)), action=jax.random.uniform(ks[1], (b, 2), minval=-1),
      reward=jax.random.normal(ks[2], (b,)), cost=(jax.random.uniform(ks[3], (b,)) < 0.3) * 1.0,
      next_obs=jax.random.normal(ks[4], (b, 3)), terminated=term, truncated=jnp.zeros(b, bool),
      policy=jnp.zeros(b, jnp.int8))


def _constant(params, value):
  """The same MLP params with zero weights and last bias `value`: Q(s, a) = value."""
  p = jax.tree.map(jnp.zeros_like, params)
  mlp = p["params"]["VmapMLP_0"]
  last = sorted(mlp, key=lambda n: int(n.split("_")[1]))[-1]
  mlp[last]["bias"] = jnp.full_like(mlp[last]["bias"], value)
  return p


@functools.lru_cache(maxsize=None)
def _learner(algo, cost_critic):
  """A small fresh learner (cached: flax init costs seconds per shape on this CPU)."""
  cfg = LearnerConfig(algo=algo, hidden=(16, 16), gamma=0.9)
  return learners.get(algo).init(jax.random.PRNGKey(0), SPEC, cfg, cost_critic=cost_critic)


def _same(a, b):
  la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
  return len(la) == len(lb) and all(np.array_equal(x, y, equal_nan=True) for x, y in zip(la, lb))


# ---- the learners' cost critic -----------------------------------------------------------

def test_cost_td_target_hand_values():
  c, t = jnp.array([1.0, 0.0, 1.0, 0.0]), jnp.array([False, False, True, True])
  v = jnp.array([2.0, 3.0, 5.0, -1.0])
  np.testing.assert_allclose(common.cost_td_target(c, t, v, gamma=0.9),
                             [1 + 0.9 * 2, 0.9 * 3, 1.0, 0.0], rtol=1e-6)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_cost_critic_target_at_known_values(algo):
  mod = learners.get(algo)
  st = _learner(algo, True)
  st = st.replace(target_cost_critic_params=_constant(st.target_cost_critic_params, 2.0))
  b = _batch(jax.random.PRNGKey(1))
  loss = jax.jit(mod.cost_critic_loss)
  _, aux = loss(st.cost_critic_params, st, b, jax.random.PRNGKey(2))
  want = b.cost + 0.9 * (1.0 - b.terminated) * 2.0  # Q_c' = 2 at any (s', a')
  np.testing.assert_allclose(aux["cost_target"], want.mean(), rtol=1e-6)
  # The reward is not in it: the same batch with other rewards gives the same target.
  _, aux2 = loss(st.cost_critic_params, st, b.replace(reward=b.reward + 5.0),
                 jax.random.PRNGKey(2))
  assert float(aux2["cost_target"]) == float(aux["cost_target"])


def _polyak(target, online, tau):
  """The Polyak step written out here, so that the program comparison below also guards
  `common.soft_update` instead of re-using it."""
  return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def _old_update(mod, st, batch, key):
  """The update as it was before the cost critic existed, from the module's own pieces
  (with the same metrics, so that under jit both are the same program)."""
  cfg = st.config
  if mod is learners.sac:
    a_opt, c_opt, al_opt = mod._opts(cfg)
    kc, ka = jax.random.split(key)
    cp, co, cl, aux = common.grad_step(mod.critic_loss, st.critic_params, st.critic_opt, c_opt,
                                       st, batch, kc)
    ap, ao, al, logp = common.grad_step(mod.actor_loss, st.actor_params, st.actor_opt, a_opt,
                                        st, cp, batch.obs, ka)
    la, lo, _, _ = common.grad_step(mod.alpha_loss, st.log_alpha, st.alpha_opt, al_opt, logp,
                                    -float(st.spec.action_size))
    return st.replace(actor_params=ap, critic_params=cp, actor_opt=ao, critic_opt=co,
                      target_critic_params=_polyak(st.target_critic_params, cp,
                                                              cfg.tau),
                      log_alpha=la, alpha_opt=lo, steps=st.steps + 1), {
                          "critic_loss": cl, "actor_loss": al, "q": aux["q"],
                          "alpha": jnp.exp(la), "entropy": -logp.mean()}
  a_opt, c_opt = mod._opts(cfg)
  cp, co, cl, aux = common.grad_step(mod.critic_loss, st.critic_params, st.critic_opt, c_opt,
                                     st, batch, key)
  ap, ao, al, _ = common.grad_step(mod.actor_loss, st.actor_params, st.actor_opt, a_opt, st,
                                   cp, batch.obs)
  return st.replace(actor_params=ap, critic_params=cp, actor_opt=ao, critic_opt=co,
                    target_actor_params=_polyak(st.target_actor_params, ap, cfg.tau),
                    target_critic_params=_polyak(st.target_critic_params, cp,
                                                            cfg.tau), steps=st.steps + 1), {
                        "critic_loss": cl, "actor_loss": al, "q": aux["q"]}


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_plain_learner_is_the_old_program_and_lambda_moves_the_lag_actor(algo):
  mod = learners.get(algo)
  plain, lag = _learner(algo, False), _learner(algo, True)
  assert plain.cost_critic_params is None and lag.cost_critic_params is not None
  assert len(jax.tree.leaves(plain)) < len(jax.tree.leaves(lag))
  assert _same(plain.actor_params, lag.actor_params)  # the cost critic draws its own key
  assert _same(plain.critic_params, lag.critic_params)
  # Without the cost critic, `update` traces to exactly the program of the old update
  # (same primitives, same order): bit-identical results, with no compile needed to see it.
  b, k = _batch(jax.random.PRNGKey(10)), jax.random.PRNGKey(1)
  new_prog = str(jax.make_jaxpr(mod.update)(plain, b, k))
  assert new_prog == str(jax.make_jaxpr(lambda s, bb, kk: _old_update(mod, s, bb, kk))(plain, b, k))
  assert "cost" not in str(jax.make_jaxpr(lambda s: mod.update(s, b, k)[1])(plain))
  # With it: cost-critic metrics, and lambda changes the actor step (and only lambda).
  up = jax.jit(mod.update)
  lag0, m = up(lag, b, k, jnp.zeros(()))
  lag5, _ = up(lag, b, k, jnp.asarray(5.0))
  assert {"cost_q", "cost_critic_loss"} <= set(m)
  assert not _same(lag0.actor_params, lag5.actor_params)
  assert _same((lag0.critic_params, lag0.cost_critic_params),
               (lag5.critic_params, lag5.cost_critic_params))
  assert not _same(lag0.cost_critic_params, lag.cost_critic_params)  # the cost critic learns


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_actor_objective_q_r_minus_lambda_q_c(algo):
  mod = learners.get(algo)
  st = _learner(algo, True)
  qr, qc = _constant(st.critic_params, 2.0), _constant(st.cost_critic_params, 3.0)
  obs = jax.random.normal(jax.random.PRNGKey(1), (16, 3))
  if algo == "sac":
    loss, logp = mod.actor_loss(st.actor_params, st, qr, obs, jax.random.PRNGKey(2), qc, 0.5)
    loss = loss - jnp.mean(jnp.exp(st.log_alpha) * logp)  # the entropy term aside
  else:
    loss, _ = mod.actor_loss(st.actor_params, st, qr, obs, qc, 0.5)
  np.testing.assert_allclose(loss, -(2.0 - 0.5 * 3.0), rtol=1e-5)


# ---- the cost window ---------------------------------------------------------------------

def test_cost_window_keeps_the_last_w_finished_episodes():
  w = CostWindow(costs=jnp.zeros(3), count=jnp.zeros((), jnp.int32))
  assert np.isnan(float(w.mean()))  # no episode yet: the multiplier does not move
  w = w.add(jnp.array([4.0, 9.0, 2.0]), jnp.array([True, False, True]))
  assert float(w.mean()) == 3.0 and int(w.count) == 2
  # Five finish at once into a window of 3: the last three of them are kept.
  w = w.add(jnp.array([10.0, 20.0, 30.0, 40.0, 50.0]), jnp.ones(5, bool))
  np.testing.assert_allclose(sorted(np.asarray(w.costs)), [30.0, 40.0, 50.0])
  w = w.add(jnp.array([7.0, 0.0]), jnp.array([False, True]))
  np.testing.assert_allclose(float(w.mean()), (40.0 + 50.0 + 0.0) / 3, rtol=1e-6)


# ---- the algorithm -----------------------------------------------------------------------

def _small(algo="sac", lagrangian=False, **kw):
  learner = kw.pop("learner", {})
  base = dict(learner=default_learner(algo, hidden=(32, 32), batch_size=64, actor_lr=3e-3,
                                      critic_lr=3e-3, init_alpha=0.05, **learner),
              num_envs=16, updates_per_iter=2, learning_starts=64,
              buffer=BufferConfig(capacity=4096), lagrangian=lagrangian)
  return OffPolicyConfig(**{**base, **kw})


def test_contract_shapes_and_determinism():
  p = _probe("sac", True)
  a, c, warm, reps = p["alg"], p["carry"], p["warm"], p["reports"]
  assert (a.name, a.steps_per_iter, a.warmup_iters) == ("SAC-Lag", 16, 4)
  assert reps.cost.shape == (300, 2) and reps.episodes.count.shape == (300, 2)
  np.testing.assert_array_equal(reps.episodes.count, 16.0)  # one-step episodes, 16 envs
  names = {"critic_loss", "actor_loss", "q", "alpha", "entropy", "cost_critic_loss", "cost_q",
           "lagrange_multiplier", "episode_cost_estimate"}
  assert set(reps.metrics) == names and all(v.shape == (300, 2) for v in reps.metrics.values())
  # Warm-up reports the same names (NaN learner metrics: no update) and never moves lambda.
  assert set(warm.metrics) == names and np.isnan(warm.metrics["q"]).all()
  np.testing.assert_array_equal(warm.metrics["lagrange_multiplier"], 0.0)
  assert (np.asarray(reps.metrics["lagrange_multiplier"]) >= 0).all()
  sc = a.scalars(c)
  np.testing.assert_array_equal(sc["buffer_size"], [4096.0, 4096.0])  # full ring
  np.testing.assert_array_equal(sc["lagrange_multiplier"], reps.metrics["lagrange_multiplier"][-1])
  ev = jax.jit(a.evaluate)(c, jnp.stack([jax.random.PRNGKey(0)] * 2))
  assert {"eval_reward", "eval_cost", "eval_cost_rate"} <= set(ev)
  assert all(np.isfinite(v).all() and v.shape == (2,) for v in ev.values())
  np.testing.assert_array_equal(ev["eval_cost"], 0.0)  # the deterministic actor: safe arm
  # Same seeds, same everything (the compiled run again); another seed, another run.
  again = p["run"](a.init([0, 1]))
  assert _same((c, warm, reps), again)
  other = p["run"](a.init([7, 1]))
  assert not _same(c.learner.actor_params, other[0].learner.actor_params)
  assert _same(jax.tree.map(lambda x: x[1], c.learner.actor_params),
               jax.tree.map(lambda x: x[1], other[0].learner.actor_params))  # seed 1 alone


def test_warmup_stores_transitions_through_auto_reset():
  env = make_fake("fake:PointMass", episode_length=3)
  cfg = _small("ddpg", True, num_envs=2, learning_starts=7, buffer=BufferConfig(capacity=64))
  a = OffPolicy(env, cfg, episode_length=3, eval_episodes=1)
  assert a.warmup_iters == 4  # ceil(7 / 2)
  warm = jax.jit(lambda c: a.iteration(c, warmup=True))
  c0 = c = a.init([0])
  reps = []
  for _ in range(4):
    c, r = warm(c)
    reps.append(r)
  d = jax.tree.map(lambda x: np.asarray(x[0, :8]), c.buffer.data)  # iteration t, env e: 2t + e
  assert int(c.buffer.size[0]) == 8
  np.testing.assert_array_equal(d.truncated, [0, 0, 0, 0, 1, 1, 0, 0])  # the 3-step cut
  assert not d.terminated.any() and (np.abs(d.action) <= 1).all()
  # next_obs is the step's own outcome, also at the cut (the final obs, not the reset one):
  # PointMass moves pos (obs[:2]) by 0.1 * action.
  np.testing.assert_allclose(d.next_obs[:, :2], d.obs[:, :2] + 0.1 * d.action, atol=1e-6)
  np.testing.assert_array_equal(d.next_obs[:4], d.obs[2:6])
  assert not np.allclose(d.next_obs[4:6], d.obs[6:8])  # a fresh episode after the cut
  np.testing.assert_array_equal([float(r.episodes.count[0]) for r in reps], [0, 0, 2, 0])
  assert int(c.window.count[0]) == 2  # both finished episodes' costs in the window
  np.testing.assert_allclose(2 * float(CostWindow.mean(jax.tree.map(lambda x: x[0], c.window))),
                             float(reps[2].episodes.cost[0]), rtol=1e-6)
  assert _same((c.learner, c.lagrange), (c0.learner, c0.lagrange))  # no learning in warm-up


class LinearCostBandit(ConstrainedBandit):
  """One step, reward `a`, cost `max(a, 0)`: smooth in `a`, so a deterministic actor gets a
  gradient everywhere. On `fake:Bandit` (step-shaped reward) DDPG's tanh actor saturates at
  whichever arm it reaches first, where both critics are flat, and lambda cannot pull it back
  (seen: lambda 4 and still the risky arm). Constrained optimum at cost limit d: `a = d`."""

  @classmethod
  def outcome(cls, a):
    return a.astype(jnp.float32), jnp.maximum(a, 0.0).astype(jnp.float32)


@functools.lru_cache(maxsize=None)
def _probe(algo, lagrangian, iters=300):
  """Trains 2 seeds on a one-step bandit (SAC: fake:Bandit, DDPG: LinearCostBandit) with
  cost limit 0.1: warm-up and `iters` iterations in one compiled `run(carry)`.

  Returns a dict: `alg`, `run`, and run's results `carry`, `warm` (the warm-up Reports) and
  `reports` (leaves `[iters, 2]`), `rew` / `cost` (mean training episode reward / cost
  per iteration, `[iters, 2]`).
  """
  env = make_fake("fake:Bandit") if algo == "sac" else LinearCostBandit()
  cfg = _small(algo, lagrangian, lagrange=LagrangeConfig(cost_limit=0.1, init=0.0, lr=0.01))
  a = OffPolicy(env, cfg, episode_length=1, eval_episodes=2)

  @jax.jit
  def run(c):
    c, warm = jax.lax.scan(lambda c, _: a.iteration(c, warmup=True), c, None,
                           length=a.warmup_iters)
    c, reps = jax.lax.scan(lambda c, _: a.iteration(c), c, None, length=iters)
    return c, warm, reps

  c, warm, reps = run(a.init([0, 1]))
  rew, cost = (np.asarray(x) for x in reps.episodes.means())
  return dict(alg=a, run=run, carry=c, warm=warm, reports=reps, rew=rew, cost=cost)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_probe_lagrangian_cuts_cost_plain_does_not(algo):
  # Random actions: reward 0.75 / cost 0.5 (fake:Bandit), 0 / 0.25 (linear).
  plain, lag = _probe(algo, False), _probe(algo, True)
  rew, cost = plain["rew"], plain["cost"]
  assert rew[-100:].mean() > max(0.9, rew[:5].mean() + 0.1)  # improves: risky arm / a = 1
  assert cost[-100:].mean() > 0.8  # and pays its cost, as it should unconstrained
  assert lag["cost"][-100:].mean() < 0.25 < cost[-100:].mean()  # near the 0.1 limit
  lam = np.asarray(lag["reports"].metrics["lagrange_multiplier"])
  assert np.all(lam.max(0) > 0.5)  # it rose against the early violations
  # It keeps what reward the constraint allows (safe arm 0.5 / a = d: 0.1), not less.
  assert lag["rew"][-100:].mean() > (0.45 if algo == "sac" else -0.1)


# ---- bad settings ------------------------------------------------------------------------

@pytest.mark.parametrize("kw, match", [
    (dict(learner=LearnerConfig(conservative=True)), "conservative"),
    (dict(learner=LearnerConfig(algo="td3")), "unknown learner"),
    (dict(num_envs=0), "num_envs"), (dict(updates_per_iter=0), "updates_per_iter"),
    (dict(cost_window=0), "cost_window"), (dict(learning_starts=-1), "learning_starts"),
    (dict(buffer=BufferConfig(capacity=8)), "capacity"),
    (dict(buffer=BufferConfig(obs_dtype="int8")), "obs_dtype"),
    (dict(lagrange=LagrangeConfig(cost_limit=-1.0)), "cost_limit"),
])
def test_bad_settings_raise(kw, match):
  with pytest.raises(ValueError, match=match):
    OffPolicy(ConstrainedBandit(), dataclasses.replace(OffPolicyConfig(), **kw),
              episode_length=1, eval_episodes=1)


def test_defaults_and_bad_eval_episodes():
  cfg = OffPolicyConfig()
  assert (cfg.learner.hidden, cfg.learner.batch_size, cfg.lagrange.cost_limit) == (
      (256, 256), 256, 25.0)
  assert 16_000 % cfg.num_envs == 0
  assert OffPolicyConfig.make("ddpg", lagrangian=True).learner.algo == "ddpg"
  with pytest.raises(ValueError, match="eval_episodes"):
    OffPolicy(ConstrainedBandit(), cfg, episode_length=1, eval_episodes=0)
