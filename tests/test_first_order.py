"""FOCOPS and CUP: their losses on exact values (jit and no-jit), the per-sample KL gate,
and both holding the bandit's cost limit that plain PPO breaks (test_onpolicy)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.fake import ConstrainedBandit
from sgawp_jax.baselines.first_order import (CUP, FOCOPS, CUPConfig, FOCOPSConfig,
                                             cup_projection_loss, focops_loss)
from sgawp_jax.learners.lagrange import LagrangeConfig
from tests_helpers_onpolicy import train

VARIANTS = pytest.mark.parametrize("jit", [True, False], ids=["jit", "nojit"])


@VARIANTS
def test_focops_loss_gates_each_sample_by_its_kl(jit):
  logp = jnp.array([0.0, -0.1, 0.2, 0.0])
  old = jnp.array([0.0, 0.0, 0.0, -0.5])
  kl = jnp.array([0.01, 0.03, 0.0, 0.02])  # the 2nd is past eta = 0.02: out
  adv = jnp.array([1.0, 2.0, -1.0, 0.5])
  f = jax.jit(focops_loss, static_argnames=("lam", "eta")) if jit else focops_loss
  got = f(logp, old, kl, adv, lam=1.5, eta=0.02)
  ratio = np.exp(np.array(logp) - np.array(old))
  keep = np.array([1, 0, 1, 1.0])
  want = np.mean((np.array(kl) - ratio * np.array(adv) / 1.5) * keep)
  np.testing.assert_allclose(got, want, rtol=1e-6)
  # No gradient through the gate: moving a kept sample's KL moves the loss by 1/B.
  g = jax.grad(lambda k: focops_loss(logp, old, k, adv, lam=1.5, eta=0.02))(kl)
  np.testing.assert_allclose(g, keep / 4, rtol=1e-6)


@VARIANTS
def test_cup_projection_loss_on_exact_values(jit):
  logp, old = jnp.array([0.1, -0.2, 0.0]), jnp.array([0.0, 0.0, 0.3])
  cadv, kl = jnp.array([1.0, -2.0, 0.5]), jnp.array([0.0, 0.01, 0.02])
  f = jax.jit(cup_projection_loss, static_argnames="coef") if jit else cup_projection_loss
  got = f(logp, old, cadv, kl, nu=jnp.float32(0.7), coef=5.95)
  ratio = np.exp(np.array(logp) - np.array(old))
  np.testing.assert_allclose(got, np.mean(0.7 * 5.95 * ratio * np.array(cadv) + np.array(kl)),
                             rtol=1e-6)


@pytest.mark.parametrize("cls,cfg_cls", [(FOCOPS, FOCOPSConfig), (CUP, CUPConfig)])
def test_holds_the_bandits_cost_limit(cls, cfg_cls):
  """fake:Bandit with a cost limit of 0.1 per (one-step) episode, the multiplier started
  high as in PPO-Lag's test (with the reward advantage standardised and the cost's only
  centred, nu must pass 2 before the safe arm is preferred here, so the cap is raised):
  the policy ends near the limit with the safe arm's reward."""
  alg = cls(ConstrainedBandit(), cfg_cls(
      num_envs=8, unroll_length=16, value_minibatches=2, value_epochs=5, num_minibatches=2,
      stagger_groups=1, lagrange=LagrangeConfig(cost_limit=0.1, init=5.0, lr=0.1,
                                                max_value=6.0)),
      episode_length=1, eval_episodes=16)
  _, rep = train(alg, [0, 1], 30)
  rew, cost = (np.asarray(x) for x in rep.episodes.means())
  assert (cost[-5:].mean(0) < 0.2).all(), cost[-5:]
  assert (rew[-5:].mean(0) > 0.45).all(), rew[-5:]
  lam = np.asarray(rep.metrics["lagrange_multiplier"])
  assert (lam <= 6.0 + 1e-6).all()  # the cap
