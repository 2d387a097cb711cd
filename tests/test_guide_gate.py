"""`LearnerConfig.guide_gate`: the safety actor's guide term only
on the samples where its own objective rates the guide action at least as high as its own
deterministic action."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners.buffer import Transition
from sgawp_jax.learners.config import LearnerConfig
from sgawp_jax.learners import Spec, common, ddpg, sac

LEARNERS = {"sac": sac, "ddpg": ddpg}


@pytest.mark.parametrize("jit", [True, False])
def test_guide_loss_with_a_mask_exact_values(jit):
  f = jax.jit(common.guide_loss, static_argnums=2) if jit else common.guide_loss
  action = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.5]])
  guide = jnp.array([[1.0, 1.0], [0.0, 0.0], [0.5, -0.5]])  # squared distances 2, 1, 1
  np.testing.assert_allclose(f(action, guide, 0.3), 0.3 * 4.0 / 3.0, rtol=1e-6)
  np.testing.assert_allclose(f(action, guide, 0.3, jnp.array([1.0, 0.0, 1.0])),
                             0.3 * 3.0 / 3.0, rtol=1e-6)  # the mean stays over all 3
  np.testing.assert_allclose(f(action, guide, 0.3, jnp.zeros(3)), 0.0)


@pytest.mark.parametrize("jit", [True, False])
def test_gate_is_one_where_the_objective_prefers_the_guide(jit):
  # objective(a) = -(a_0 - 0.5)^2: the best action has a_0 = 0.5.
  objective = lambda a: -(a[:, 0] - 0.5) ** 2
  f = jax.jit(lambda a, g: common.guide_gate(objective, a, g)) if jit else (
      lambda a, g: common.guide_gate(objective, a, g))
  action = jnp.array([[0.0, 0.0], [0.5, 0.0], [0.9, 0.0], [0.2, 0.0]])
  guide = jnp.array([[0.4, 1.0], [0.0, 0.0], [0.6, 0.0], [0.8, 0.0]])  # tie in the last
  np.testing.assert_array_equal(f(action, guide), [1.0, 0.0, 1.0, 1.0])
  # No gradient reaches the actions through the gate.
  grad = jax.grad(lambda a: common.guide_gate(objective, a, guide).sum())(action)
  np.testing.assert_array_equal(grad, 0.0)


def _batch(n: int = 32, obs: int = 4, act: int = 2) -> Transition:
  k = jax.random.split(jax.random.PRNGKey(3), 4)
  return Transition(obs=jax.random.normal(k[0], (n, obs)),
                    action=jax.random.uniform(k[1], (n, act), minval=-1, maxval=1),
                    reward=jax.random.normal(k[2], (n,)),
                    cost=(jax.random.uniform(k[3], (n,)) < 0.3).astype(jnp.float32),
                    next_obs=jax.random.normal(k[0], (n, obs)) * 0.5,
                    terminated=jnp.zeros(n, bool), truncated=jnp.zeros(n, bool),
                    policy=jnp.zeros(n, jnp.int8))


def _det(algo, st, obs):
  if algo == "sac":
    return jnp.tanh(sac._nets(st.config, st.spec)[0].apply(st.actor_params, obs)[0])
  return ddpg._nets(st.config, st.spec)[0].apply(st.actor_params, obs)


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
@pytest.mark.parametrize("cost_critic", [True, False])
def test_update_gates_the_guide_by_the_learners_own_objective(algo, cost_critic):
  mod = LEARNERS[algo]
  cfg = LearnerConfig(algo=algo, hidden=(16,), guide_weight=0.5, guide_gate=True,
                      pessimistic_cost=True)
  st = mod.init(jax.random.PRNGKey(0), Spec(4, 2), cfg, cost_critic=cost_critic)
  b, key, lam = _batch(), jax.random.PRNGKey(5), jnp.asarray(1.5)
  guide = jax.random.uniform(jax.random.PRNGKey(6), (32, 2), minval=-1, maxval=1)
  chex.clear_trace_counter()
  update = jax.jit(chex.assert_max_traces(n=1)(mod.update))
  new, m = update(st, b, key, lam, guide)
  update(st, b, jax.random.PRNGKey(8), lam, guide)  # same shapes: no retrace

  # The same mask by hand: the objective at the critics after this update's critic steps.
  crit = new.critic_params
  cost_params = new.cost_critic_params if cost_critic else None
  obj = lambda a: mod.objective(st, crit, b.obs, a, cost_params, lam if cost_critic else 0.0)
  mask = np.asarray(obj(guide) >= obj(_det(algo, st, b.obs)), np.float32)
  assert 0.0 < mask.mean() < 1.0  # a real mix, so the gate is tested both ways
  np.testing.assert_allclose(m["guide_accept"], mask.mean(), rtol=1e-6)

  # The actor step equals the one of the ungated learner given that mask as weights.
  plain_cfg = cfg.__class__(**{**cfg.__dict__, "guide_gate": False})
  plain = mod.init(jax.random.PRNGKey(0), Spec(4, 2), plain_cfg, cost_critic=cost_critic)
  args = ((key,) if algo == "sac" else ()) + (cost_params, lam if cost_critic else 0.0)
  loss_gated = mod.actor_loss(st.actor_params, st, crit, b.obs, *args, guide, None,
                              jnp.asarray(mask))[0]
  loss_plain = mod.actor_loss(plain.actor_params, plain, crit, b.obs, *args, guide)[0]
  loss_none = mod.actor_loss(st.actor_params, st, crit, b.obs, *args, None)[0]
  mu = _det(algo, st, b.obs)
  np.testing.assert_allclose(loss_gated - loss_none,
                             common.guide_loss(mu, guide, 0.5, jnp.asarray(mask)), rtol=1e-4,
                             atol=1e-6)
  assert float(loss_plain) > float(loss_gated)  # the gate drops some of the pull


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_no_gate_metric_without_the_flag_or_without_a_guide(algo):
  mod = LEARNERS[algo]
  st = mod.init(jax.random.PRNGKey(0), Spec(4, 2),
                LearnerConfig(algo=algo, hidden=(8,), guide_weight=0.5), cost_critic=True)
  # Which metrics an update returns is fixed at trace time: shapes only, no run.
  _, m = jax.eval_shape(mod.update, st, _batch(), jax.random.PRNGKey(1), jnp.asarray(0.5),
                        jnp.zeros((32, 2)))
  assert "guide_accept" not in m
  gated = mod.init(jax.random.PRNGKey(0), Spec(4, 2),
                   LearnerConfig(algo=algo, hidden=(8,), guide_weight=0.5, guide_gate=True),
                   cost_critic=True)
  _, m = jax.eval_shape(mod.update, gated, _batch(), jax.random.PRNGKey(1), jnp.asarray(0.5),
                        None)
  assert "guide_accept" not in m
