"""Two levers of the safety learner:
`LearnerConfig.normalize_multiplier`, the actor's Lagrangian objective divided by
`1 + lambda`, and `LearnerConfig.cost_min_candidates`, the cost critic bootstrapped with
the least-cost of the policy's next action and K random ones."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners.buffer import Transition
from sgawp_jax.learners.config import LearnerConfig
from sgawp_jax.learners import Spec, common, ddpg, sac
from sgawp_jax.learners.networks import sample_tanh_gaussian

LEARNERS = {"sac": sac, "ddpg": ddpg}


@pytest.mark.parametrize("jit", [True, False])
def test_lagrangian_q_exact_values(jit):
  f = jax.jit(common.lagrangian_q, static_argnums=3) if jit else common.lagrangian_q
  q_r, q_c = jnp.array([1.0, 2.0, -1.0]), jnp.array([0.5, 0.0, 2.0])
  np.testing.assert_allclose(f(q_r, q_c, 3.0, False), [-0.5, 2.0, -7.0], rtol=1e-6)
  np.testing.assert_allclose(f(q_r, q_c, 3.0, True), [-0.125, 0.5, -1.75], rtol=1e-6)
  # lambda = 0: both are Q_r.
  np.testing.assert_array_equal(f(q_r, q_c, 0.0, True), q_r)


def _parts(algo: str, normalize: bool, lam: float, guide: jax.Array | None = None):
  """(actor loss, its entropy part `E[alpha log pi]` (0 for DDPG), Q_c at the actor's
  actions, guide term) for one state and batch; the same key every call."""
  cfg = LearnerConfig(algo=algo, hidden=(8,), pessimistic_cost=True, guide_weight=0.3,
                      normalize_multiplier=normalize)
  st = LEARNERS[algo].init(jax.random.PRNGKey(0), Spec(4, 2), cfg, cost_critic=True)
  obs = jax.random.normal(jax.random.PRNGKey(1), (32, 4))
  key = jax.random.PRNGKey(2)
  if algo == "sac":
    loss, logp = sac.actor_loss(st.actor_params, st, st.critic_params, obs, key,
                                st.cost_critic_params, lam, guide)
    ent = float(jnp.mean(jnp.exp(st.log_alpha) * logp))
    mean, log_std = sac._nets(cfg, st.spec)[0].apply(st.actor_params, obs)
    action = sample_tanh_gaussian(mean, log_std, key)[0]
    mu = jnp.tanh(mean)
  else:
    loss, _ = ddpg.actor_loss(st.actor_params, st, st.critic_params, obs,
                              st.cost_critic_params, lam, guide)
    ent = 0.0
    action = mu = ddpg._nets(cfg, st.spec)[0].apply(st.actor_params, obs)
  q_c = float(common.cost_q(st.cost_critic_params, cfg.hidden, obs, action, True).mean())
  g = 0.0 if guide is None else float(common.guide_loss(mu, guide, cfg.guide_weight))
  return float(loss), ent, q_c, g


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_the_q_part_of_the_actor_loss_is_divided_by_one_plus_lambda(algo):
  lam = 2.5
  plain, ent, _, _ = _parts(algo, False, lam)
  norm, ent_n, _, _ = _parts(algo, True, lam)
  assert ent == ent_n
  np.testing.assert_allclose((norm - ent) * (1 + lam), plain - ent, rtol=1e-5)
  # At lambda = 0 the flag changes nothing.
  assert _parts(algo, False, 0.0)[0] == _parts(algo, True, 0.0)[0]


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_large_lambda_limit_is_the_cost_critic_plus_the_guide(algo):
  guide = jnp.full((32, 2), 0.5)
  lam = 1e6
  norm, ent, q_c, g = _parts(algo, True, lam, guide)
  assert g > 0.01  # the guide term is a real part of the limit here
  np.testing.assert_allclose(norm, ent + q_c + g, rtol=1e-4, atol=1e-5)
  # Without the flag the cost term outweighs the guide by lambda.
  plain, _, _, _ = _parts(algo, False, lam, guide)
  assert abs(plain) > 1e3 * abs(norm)


# ---- the least-cost bootstrap ---------------------------------------------------------------

def _cost_batch(n: int = 16) -> Transition:
  k1, k2, k3 = jax.random.split(jax.random.PRNGKey(7), 3)
  return Transition(obs=jax.random.normal(k1, (n, 3)), action=jax.random.uniform(k2, (n, 2)),
                    reward=jnp.zeros(n), cost=jnp.linspace(0.0, 1.0, n),
                    next_obs=jax.random.normal(k3, (n, 3)),
                    terminated=jnp.arange(n) % 5 == 0, truncated=jnp.zeros(n, bool),
                    policy=jnp.zeros(n, jnp.int8))


@pytest.mark.parametrize("jit", [True, False])
def test_least_cost_target_is_the_min_over_the_policy_action_and_k_uniform_ones(jit):
  hidden, gamma, k = (8,), 0.9, 5
  net = common.cost_critic_net(hidden, True)
  params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 3)), jnp.zeros((1, 2)))
  # A target critic well above 0, so the floor at 0 does not hide the min.
  target = jax.tree.map(lambda x: x + 0.2, net.init(jax.random.PRNGKey(1), jnp.zeros((1, 3)),
                                                    jnp.zeros((1, 2))))
  b, nxt, key = _cost_batch(), jnp.zeros((16, 2)), jax.random.PRNGKey(9)
  loss = lambda m: common.cost_critic_loss(params, target, hidden, b, nxt, gamma, True, m, key)
  loss = jax.jit(loss, static_argnums=0) if jit else loss
  cand = np.asarray(jax.random.uniform(jax.random.fold_in(key, 1), (k, 16, 2), minval=-1.0,
                                       maxval=1.0))
  q_all = np.stack([np.asarray(net.apply(target, b.next_obs, a)).max(0)
                    for a in [np.asarray(nxt)] + list(cand)])  # [K + 1, B]
  assert (q_all.min(0) > 0).all() and (q_all.min(0) < q_all[0]).any()
  cont = gamma * (1 - np.asarray(b.terminated, np.float64))
  y_min = np.asarray(b.cost) + cont * q_all.min(0)
  y_pol = np.asarray(b.cost) + cont * q_all[0]
  np.testing.assert_allclose(loss(k)[1]["cost_target"], y_min.mean(), rtol=1e-5)
  np.testing.assert_allclose(loss(0)[1]["cost_target"], y_pol.mean(), rtol=1e-5)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_learners_bootstrap_lower_with_candidates_and_validate_them(algo):
  mod, key = LEARNERS[algo], jax.random.PRNGKey(4)
  b = _cost_batch()
  b = b.replace(obs=jnp.concatenate([b.obs, b.obs[:, :1]], -1),
                next_obs=jnp.concatenate([b.next_obs, b.next_obs[:, :1]], -1))
  targets = []
  for k in (0, 32):
    cfg = LearnerConfig(algo=algo, hidden=(8,), pessimistic_cost=True, cost_min_candidates=k)
    st = mod.init(jax.random.PRNGKey(0), Spec(4, 2), cfg, cost_critic=True)
    st = st.replace(target_cost_critic_params=jax.tree.map(lambda x: x + 0.2,
                                                           st.target_cost_critic_params))
    targets.append(float(mod.cost_critic_loss(st.cost_critic_params, st, b, key)[1]["cost_target"]))
  assert targets[1] < targets[0]
  with pytest.raises(ValueError, match="cost_min_candidates"):
    LearnerConfig(algo=algo, cost_min_candidates=-1).validate()
