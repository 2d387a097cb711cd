"""`LearnerConfig.cost_termination`: the reward critic's bootstrap stops at a cost (the
early-terminated MDP's value); the env, the cost critic and everything else are unchanged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners.buffer import Transition
from sgawp_jax.learners.config import LearnerConfig
from sgawp_jax.learners import Spec, common, ddpg, sac


LEARNERS = {"sac": sac, "ddpg": ddpg}


def _batch(cost: jax.Array, terminated: jax.Array | None = None) -> Transition:
  n = cost.shape[0]
  k1, k2, k3 = jax.random.split(jax.random.PRNGKey(3), 3)
  return Transition(obs=jax.random.normal(k1, (n, 4)), action=jax.random.uniform(k2, (n, 2)),
                    reward=jnp.linspace(-0.5, 1.0, n), cost=cost,
                    next_obs=jax.random.normal(k3, (n, 4)),
                    terminated=jnp.zeros(n, bool) if terminated is None else terminated,
                    truncated=jnp.zeros(n, bool), policy=jnp.zeros(n, jnp.int8))


@pytest.mark.parametrize("jit", [True, False])
def test_bootstrap_stops_at_termination_and_at_a_cost_only_with_the_flag(jit):
  stop = jax.jit(common.bootstrap_stop, static_argnums=2) if jit else common.bootstrap_stop
  term = jnp.array([False, True, False, True])
  cost = jnp.array([0.0, 0.0, 1.0, 0.5])
  np.testing.assert_array_equal(stop(term, cost, False), [False, True, False, True])
  np.testing.assert_array_equal(stop(term, cost, True), [False, True, True, True])


def _state(algo: str, flag: bool, cost_critic: bool = False):
  cfg = LearnerConfig(algo=algo, hidden=(8,), cost_termination=flag)
  st = LEARNERS[algo].init(jax.random.PRNGKey(0), Spec(4, 2), cfg, cost_critic=cost_critic)
  # Target critics far from 0, so a bootstrap that is (not) cut shows in the target.
  return st.replace(target_critic_params=jax.tree.map(lambda x: x + 0.3,
                                                      st.target_critic_params))


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_the_flag_is_a_termination_at_every_costly_transition(algo):
  mod, key = LEARNERS[algo], jax.random.PRNGKey(5)
  cost = jnp.array([0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 1.0, 0.0])
  on, off = _state(algo, True), _state(algo, False)
  loss_on, aux_on = mod.critic_loss(on.critic_params, on, _batch(cost), key)
  loss_ref, aux_ref = mod.critic_loss(off.critic_params, off, _batch(cost, cost > 0), key)
  np.testing.assert_array_equal(loss_on, loss_ref)
  np.testing.assert_array_equal(aux_on["target"], aux_ref["target"])
  # With a cost everywhere the target is the reward alone (the plain, non-conservative one).
  all_cost = _batch(jnp.ones(8))
  np.testing.assert_allclose(mod.critic_loss(on.critic_params, on, all_cost, key)[1]["target"],
                             float(all_cost.reward.mean()), rtol=1e-6, atol=1e-7)
  assert abs(float(mod.critic_loss(off.critic_params, off, all_cost, key)[1]["target"])
             - float(all_cost.reward.mean())) > 0.05


@pytest.mark.parametrize("algo", ["sac", "ddpg"])
def test_the_cost_critic_and_a_cost_free_batch_are_unchanged(algo):
  mod, key = LEARNERS[algo], jax.random.PRNGKey(6)
  on, off = _state(algo, True, cost_critic=True), _state(algo, False, cost_critic=True)
  costly = _batch(jnp.array([0.0, 1.0, 0.0, 1.0]))
  np.testing.assert_array_equal(
      mod.cost_critic_loss(on.cost_critic_params, on, costly, key)[0],
      mod.cost_critic_loss(off.cost_critic_params, off, costly, key)[0])
  free = _batch(jnp.zeros(4))
  np.testing.assert_array_equal(mod.critic_loss(on.critic_params, on, free, key)[0],
                                mod.critic_loss(off.critic_params, off, free, key)[0])
