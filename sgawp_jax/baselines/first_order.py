"""FOCOPS (Zhang, Vuong and Ross 2020) and CUP (Yang et al. 2022): first-order constrained
policy updates on PPO's minibatch epochs, with a multiplier `nu` learned as PPO-Lag's
(Adam against the cost limit) and capped at 2 (OmniSafe 0.5.0's `lagrangian_upper_bound`).

- FOCOPS: the policy minimises, per sample with `KL_i = KL(pi_theta || pi_old)(s_i)`
  (summed over action dims),
      mean_i [(KL_i - ratio_i A_i / lambda) * 1[KL_i <= eta]],
  `A = (A_r - nu A_c) / (1 + nu)`, `lambda` 1.5 and `eta` 0.02 (`focops_lam`,
  `focops_eta`): the first-order solution of the constrained step in the policy space,
  projected back. Samples whose KL is already past `eta` drop out. (OmniSafe's
  `focops.py:98-108` broadcasts a `[B, 1]` mask against a `[B]` ratio, which scales the
  whole advantage term by the share of samples kept instead of gating each one.)
- CUP: first PPO's clipped step on the reward advantage alone (the performance
  improvement), then, from that policy `pi_1`, up to `epochs` passes of
      mean(nu coef ratio A_c + KL(pi_theta || pi_1)),  coef = (1 - gamma lam) / (1 - gamma),
  `ratio` against the rollout's policy (the cost projection), both stages stopped at the
  `target_kl` (0.01).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp

from sgawp_jax.baselines import onpolicy as op
from sgawp_jax.baselines.onpolicy_base import PolicyBatch
from sgawp_jax.baselines.ppo import PPO, PPOConfig
from sgawp_jax.learners.lagrange import LagrangeConfig


def _capped() -> LagrangeConfig:
  return LagrangeConfig(max_value=2.0)


@dataclass(frozen=True)
class FOCOPSConfig(PPOConfig):
  """FOCOPS: PPO's settings, the multiplier capped at 2."""

  lagrangian: bool = True
  lagrange: LagrangeConfig = field(default_factory=_capped)
  focops_lam: float = 1.5
  """lambda: the temperature of the policy-space solution (OmniSafe's focops_lam)."""
  focops_eta: float = 0.02
  """eta: samples whose KL(pi_theta || pi_old) exceeds it leave the loss."""

  def validate(self) -> None:
    super().validate()
    if not self.focops_lam > 0 or not self.focops_eta > 0:
      raise ValueError(f"focops_lam and focops_eta must be positive, got {self.focops_lam} "
                       f"and {self.focops_eta}")


def focops_loss(logp: jax.Array, logp_old: jax.Array, kl: jax.Array, adv: jax.Array, *,
                lam: float, eta: float) -> jax.Array:
  """FOCOPS's loss `[]` from `[B]` log-probs (new, rollout), per-sample KL and advantage."""
  ratio = jnp.exp(logp - logp_old)
  keep = jax.lax.stop_gradient((kl <= eta).astype(jnp.float32))
  return jnp.mean((kl - ratio * adv / lam) * keep)


class FOCOPS(PPO):
  """FOCOPS; see the module docstring."""

  base_name = "FOCOPS"
  config: FOCOPSConfig

  def __init__(self, *args: Any, **kwargs: Any):
    super().__init__(*args, **kwargs)
    self.name = self.base_name

  def policy_loss(self, p: Any, mb: PolicyBatch, batch: PolicyBatch
                  ) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    cfg = self.config
    mean, log_std = self.policy_net.apply(p, mb.obs)
    kl = op.gaussian_kl(mean, log_std, mb.mean, batch.log_std)  # KL(new || rollout) [B]
    loss = focops_loss(op.gaussian_logp(mb.action, mean, log_std), mb.logp, kl, mb.adv,
                       lam=cfg.focops_lam, eta=cfg.focops_eta)
    ent = op.gaussian_entropy(log_std)
    return loss - cfg.entropy_coef * ent, ((kl > cfg.focops_eta).mean(), ent)


@dataclass(frozen=True)
class CUPConfig(PPOConfig):
  """CUP: PPO's settings with the KL target 0.01, the multiplier capped at 2."""

  lagrangian: bool = True
  lagrange: LagrangeConfig = field(default_factory=_capped)
  target_kl: float = 0.01


def cup_projection_loss(logp: jax.Array, logp_old: jax.Array, cost_adv: jax.Array,
                        kl: jax.Array, *, nu: jax.Array, coef: float) -> jax.Array:
  """CUP's second-stage loss `[]`: `mean(nu coef ratio A_c + KL(pi_theta || pi_1))`."""
  ratio = jnp.exp(logp - logp_old)
  return jnp.mean(nu * coef * ratio * cost_adv + kl)


class CUP(PPO):
  """CUP; see the module docstring."""

  base_name = "CUP"
  separate_cost_adv = True
  config: CUPConfig

  def __init__(self, *args: Any, **kwargs: Any):
    super().__init__(*args, **kwargs)
    self.name = self.base_name

  def policy_update(self, params: Any, opt_state: Any, batch: PolicyBatch,
                    key: jax.Array) -> tuple[Any, Any, dict[str, jax.Array]]:
    """Both stages (one seed, batch `[B, ...]`)."""
    cfg = self.config
    k1, k2 = jax.random.split(key)
    nu = batch.multiplier
    batch = batch.replace(multiplier=None)  # a scalar: not split into minibatches
    params, opt_state, m1 = self.epochs(params, opt_state, batch, k1, self.policy_loss,
                                        cfg.target_kl)
    mean1, log_std1 = self.policy_net.apply(params, batch.obs)
    stage = batch.replace(mean=jax.lax.stop_gradient(mean1),
                          log_std=jax.lax.stop_gradient(log_std1))
    coef = (1.0 - cfg.gamma * cfg.gae_lambda) / (1.0 - cfg.gamma)

    def projection(p, mb, whole):
      mean, log_std = self.policy_net.apply(p, mb.obs)
      kl = op.gaussian_kl(mean, log_std, mb.mean, whole.log_std)  # KL(new || pi_1) [B]
      loss = cup_projection_loss(op.gaussian_logp(mb.action, mean, log_std), mb.logp,
                                 mb.cost_adv, kl, nu=nu, coef=coef)
      return loss, (jnp.zeros(()), op.gaussian_entropy(log_std))

    params, opt_state, m2 = self.epochs(params, opt_state, stage, k2, projection,
                                        cfg.target_kl)
    return params, opt_state, {**m1, "projection_loss": m2["policy_loss"],
                               "projection_epochs": m2["epochs_done"],
                               "kl": m2["kl"]}
