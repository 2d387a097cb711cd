"""The off-policy reference recipe (OmniSafe's SAC-Lag / DDPG-Lag / TD3-Lag): the delayed
actor and targets, the whole actor loss over `1 + lambda`, gradient clipping, twin
critics, the multiplier's pace and warm-up, and staggered episode starts. Exact values
where known, jit and no-jit for the math."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from envs.fake import make_fake
from sgawp_jax import learners
from sgawp_jax.baselines import offpolicy
from sgawp_jax.baselines.offpolicy import OffPolicy
from sgawp_jax.learners import buffer as buf
from sgawp_jax.learners import common, lagrange
from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.learners.lagrange import LagrangeConfig
from sgawp_jax.training import registry

SPEC = learners.Spec(obs_size=3, action_size=2)
VARIANTS = pytest.mark.parametrize("jit", [True, False], ids=["jit", "nojit"])


def _batch(key, b=32):
  ks = jax.random.split(key, 5)
  return buf.Transition(
      obs=jax.random.normal(ks[0], (b, 3)), action=jax.random.uniform(ks[1], (b, 2), minval=-1),
      reward=jax.random.normal(ks[2], (b,)), cost=(jax.random.uniform(ks[3], (b,)) < 0.3) * 1.0,
      next_obs=jax.random.normal(ks[4], (b, 3)), terminated=jnp.arange(b) % 5 == 0,
      truncated=jnp.zeros(b, bool), policy=jnp.zeros(b, jnp.int8))


def _close(a, b, **kw):
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_allclose(x, y, **kw)


def _differ(a, b):
  return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.mark.parametrize("algo,twin", [("sac", False), ("ddpg", False), ("ddpg", True)])
@VARIANTS
def test_policy_delay_moves_actor_and_targets_every_second_update(algo, twin, jit):
  mod = learners.get(algo)
  cfg = LearnerConfig(algo=algo, hidden=(8,), policy_delay=2, tau=0.1, twin_critics=twin)
  st0 = mod.init(jax.random.PRNGKey(0), SPEC, cfg, cost_critic=True)
  update = jax.jit(mod.update) if jit else mod.update
  b1, b2 = _batch(jax.random.PRNGKey(1)), _batch(jax.random.PRNGKey(2))
  st1, _ = update(st0, b1, jax.random.PRNGKey(3), jnp.float32(0.5))
  # First update: the critics learn, the actor and every target stay.
  assert _differ(st1.critic_params, st0.critic_params)
  assert _differ(st1.cost_critic_params, st0.cost_critic_params)
  _close(st1.actor_params, st0.actor_params, rtol=0, atol=0)
  _close(st1.target_critic_params, st0.target_critic_params, rtol=0, atol=0)
  _close(st1.target_cost_critic_params, st0.target_cost_critic_params, rtol=0, atol=0)
  st2, _ = update(st1, b2, jax.random.PRNGKey(4), jnp.float32(0.5))
  # Second: the actor moves, and each target is one Polyak step toward its online net.
  assert _differ(st2.actor_params, st1.actor_params)
  polyak = lambda t, o: jax.tree.map(lambda x, y: 0.9 * x + 0.1 * y, t, o)
  _close(st2.target_critic_params, polyak(st1.target_critic_params, st2.critic_params),
         rtol=1e-6, atol=1e-7)
  _close(st2.target_cost_critic_params,
         polyak(st1.target_cost_critic_params, st2.cost_critic_params), rtol=1e-6, atol=1e-7)
  if algo == "ddpg":
    _close(st2.target_actor_params, polyak(st1.target_actor_params, st2.actor_params),
           rtol=1e-6, atol=1e-7)
  # policy_delay 1 moves the actor on the first update.
  one = mod.init(jax.random.PRNGKey(0), SPEC, dataclasses.replace(cfg, policy_delay=1),
                 cost_critic=True)
  assert _differ(update(one, b1, jax.random.PRNGKey(3), jnp.float32(0.5))[0].actor_params,
                 one.actor_params)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
@VARIANTS
def test_scale_actor_loss_divides_the_whole_loss_by_one_plus_lambda(algo, jit):
  mod = learners.get(algo)
  cfg = LearnerConfig(algo=algo, hidden=(8,), guide_weight=0.3, init_alpha=0.7)
  st = mod.init(jax.random.PRNGKey(0), SPEC, cfg, cost_critic=True)
  scaled = st.replace(config=dataclasses.replace(cfg, scale_actor_loss=True))
  obs = _batch(jax.random.PRNGKey(1)).obs
  guide = jnp.full((32, 2), 0.25)
  extra = (jax.random.PRNGKey(2),) if algo == "sac" else ()

  def loss(s, lam):
    return mod.actor_loss(s.actor_params, s, s.critic_params, obs, *extra,
                          s.cost_critic_params, lam, guide)[0]

  f = jax.jit(loss) if jit else loss
  for lam in (0.0, 0.5, 3.0):
    # entropy (SAC) and guide terms included: the plain loss over 1 + lambda
    np.testing.assert_allclose(f(scaled, jnp.float32(lam)), f(st, jnp.float32(lam)) / (1 + lam),
                               rtol=1e-6)
  # Without a cost critic there is no lambda and nothing is divided.
  plain = mod.init(jax.random.PRNGKey(0), SPEC, dataclasses.replace(cfg, scale_actor_loss=True))
  unscaled = mod.init(jax.random.PRNGKey(0), SPEC, cfg)
  args = lambda s: (s.actor_params, s, s.critic_params, obs, *extra, None, 0.0, guide)
  np.testing.assert_allclose(mod.actor_loss(*args(plain))[0], mod.actor_loss(*args(unscaled))[0],
                             rtol=1e-7)


def test_clipped_adam_is_adam_on_the_clipped_gradient():
  params = {"w": jnp.array([1.0, -2.0, 3.0])}
  g = {"w": jnp.array([300.0, -400.0, 0.0])}  # norm 500
  clipped = common.adam(1e-3, 40.0)
  state = clipped.init(params)
  ref, ref_state = optax.adam(1e-3), optax.adam(1e-3).init(params)
  for k in range(3):  # the moments see the clipped gradient (norm 40), step after step
    u, state = clipped.update(g, state, params)
    norm = float(jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(g))))
    r, ref_state = ref.update(jax.tree.map(lambda x: x * 40.0 / norm, g), ref_state, params)
    _close(u, r, rtol=1e-6)
    g = jax.tree.map(lambda x: x * (k + 2.0), g)
  small = {"w": jnp.array([0.3, 0.4, 0.0])}  # norm 0.5 < 40: unchanged
  _close(clipped.update(small, clipped.init(params), params)[0],
         ref.update(small, ref.init(params), params)[0], rtol=1e-7)
  # Without a limit it is plain Adam: the same state layout (old checkpoints restore).
  assert jax.tree.structure(common.adam(1e-3).init(params)) == \
      jax.tree.structure(optax.adam(1e-3).init(params))


@VARIANTS
def test_twin_critics_sum_both_losses_against_the_min_target(jit):
  mod = learners.get("ddpg")
  cfg = LearnerConfig(algo="ddpg", hidden=(8,), twin_critics=True, gamma=0.9)
  st = mod.init(jax.random.PRNGKey(0), SPEC, cfg)
  b = _batch(jax.random.PRNGKey(1))
  loss = jax.jit(mod.critic_loss) if jit else mod.critic_loss
  got, aux = loss(st.critic_params, st, b, jax.random.PRNGKey(2))
  _, critic = mod._nets(cfg, SPEC)  # pylint: disable=protected-access
  a2 = mod._next_action(st, b.next_obs, jax.random.PRNGKey(2))  # pylint: disable=protected-access
  q_next = critic.apply(st.target_critic_params, b.next_obs, a2)  # [2, B]
  y = b.reward + 0.9 * (1 - b.terminated) * jnp.minimum(q_next[0], q_next[1])
  q = critic.apply(st.critic_params, b.obs, b.action)
  want = jnp.mean((q[0] - y) ** 2) + jnp.mean((q[1] - y) ** 2)
  np.testing.assert_allclose(got, want, rtol=1e-5)
  np.testing.assert_allclose(aux["target"], y.mean(), rtol=1e-5)


def _tiny(**kw):
  base = dict(learner=LearnerConfig(algo="sac", hidden=(8,), batch_size=8), num_envs=4,
              updates_per_iter=1, learning_starts=8, buffer=BufferConfig(capacity=256),
              lagrangian=True, lagrange=LagrangeConfig(cost_limit=0.0, init=0.0, lr=0.01),
              cost_window=4)
  return offpolicy.OffPolicyConfig(**{**base, **kw})


def test_multiplier_takes_k_steps_per_iteration_and_waits_for_its_warmup():
  env = make_fake("fake:PointMass")
  k = 3
  alg = OffPolicy(env, _tiny(lagrange_steps_per_iter=k, lagrange_warmup_steps=40),
                  episode_length=10, eval_episodes=1)
  carry = alg.init([0])
  it = jax.jit(alg.iteration, static_argnames="warmup")
  for _ in range(alg.warmup_iters):
    carry, _ = it(carry, warmup=True)
  lams, windows = [], []
  for _ in range(12):
    before = carry.lagrange
    carry, rep = it(carry)
    lams.append((before, carry.lagrange, carry.window, int(carry.learner.steps[0])))
  steps_done = lambda updates: (alg.warmup_iters + updates) * 4  # env steps after the iter
  moved = False
  for before, after, window, updates in lams:
    jc = float(offpolicy.CostWindow.mean(jax.tree.map(lambda x: x[0], window)))
    one = jax.tree.map(lambda x: x[0], before)
    if steps_done(updates) <= 40 or not np.isfinite(jc):
      np.testing.assert_array_equal(after.value, before.value)  # frozen
      continue
    want = one
    for _ in range(k):  # k Adam steps against the same J_c
      want = lagrange.update(want, jnp.float32(jc), alg.config.lagrange)
    np.testing.assert_allclose(after.value[0], want.value, rtol=1e-6)
    moved = moved or float(after.value[0]) > float(before.value[0])
  assert moved  # cost > limit 0 on the fake env: lambda rose once the warm-up was over


def test_staggered_starts_and_the_window_skips_short_first_episodes():
  env = make_fake("fake:PointMass")
  alg = OffPolicy(env, _tiny(stagger_groups=2), episode_length=10, eval_episodes=1)
  carry = alg.init([0])
  np.testing.assert_array_equal(carry.env.info["steps"][0], [0, 0, 5, 5])
  np.testing.assert_array_equal(carry.first[0], [False, False, True, True])
  it = jax.jit(alg.iteration, static_argnames="warmup")
  counts = []
  for _ in range(10):
    carry, rep = it(carry, warmup=True)
    counts.append((int(carry.window.count[0]), float(rep.episodes.count[0])))
  # Steps 5 (the short first episodes of group 2: not counted) and 10 (group 1's full ones).
  assert counts[4] == (0, 0.0) and counts[9] == (2, 2.0), counts


def test_reference_recipe_defaults():
  """The registry's sac-lag is OmniSafe's SafetyPointGoal1 recipe in per-env-step terms."""
  c = registry.get("sac-lag").default()
  lc = c.learner
  assert (lc.init_alpha, lc.autotune_alpha, lc.actor_lr, lc.critic_lr, lc.batch_size) == \
      (1e-5, False, 5e-6, 1e-3, 256)
  assert (lc.policy_delay, lc.max_grad_norm, lc.scale_actor_loss, lc.pessimistic_cost) == \
      (2, 40.0, True, False)
  assert c.updates_per_iter == c.num_envs == c.lagrange_steps_per_iter  # one per env step
  assert (c.lagrange.init, c.lagrange.lr, c.lagrange.cost_limit) == (0.0, 5e-7, 25.0)
  assert (c.lagrange_warmup_steps, c.cost_window, c.learning_starts) == (200_000, 50, 10_000)
  t = registry.get("td3-lag").default().learner
  assert t.algo == "ddpg" and t.twin_critics and t.target_noise == 0.2 and t.policy_delay == 2
  for name in ("td3", "td3-lag", "ddpg-lag"):
    registry.get(name).default().validate()
