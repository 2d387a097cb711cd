"""Flax networks: MLP actors (Gaussian-tanh for SAC, deterministic tanh for DDPG),
Q critics (an ensemble of E independent MLPs), and the ICM encoder / forward / inverse models.

All modules take unbatched or batched inputs: shapes below use `[B, ...]`.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class MLP(nn.Module):
  """Dense + ReLU stack; the last layer is linear."""

  hidden: Sequence[int]
  out: int
  out_scale: float = 1.0  # init scale of the last layer (small for policy heads)

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    for h in self.hidden:
      x = nn.relu(nn.Dense(h)(x))
    return nn.Dense(self.out, kernel_init=nn.initializers.variance_scaling(
        self.out_scale, "fan_in", "uniform"))(x)


class GaussianActor(nn.Module):
  """SAC actor: `obs [B, O] -> (mean [B, A], log_std [B, A])` of the pre-tanh Gaussian."""

  hidden: Sequence[int]
  action_size: int

  @nn.compact
  def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    out = MLP(self.hidden, 2 * self.action_size, out_scale=0.01)(obs)
    mean, log_std = jnp.split(out, 2, axis=-1)
    # A soft clamp keeps gradients alive at the bounds (a hard clip would zero them).
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(log_std) + 1.0)
    return mean, log_std


class DeterministicActor(nn.Module):
  """DDPG actor: `obs [B, O] -> action [B, A]` in [-1, 1]."""

  hidden: Sequence[int]
  action_size: int

  @nn.compact
  def __call__(self, obs: jax.Array) -> jax.Array:
    return jnp.tanh(MLP(self.hidden, self.action_size, out_scale=0.01)(obs))


class Critic(nn.Module):
  """Ensemble of `n` Q functions: `(obs [B, O], action [B, A]) -> q [n, B]`."""

  hidden: Sequence[int]
  n: int = 2

  @nn.compact
  def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
    x = jnp.concatenate([obs, action], axis=-1)
    # nn.vmap gives each member its own parameters and fuses them into batched matmuls.
    ensemble = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=0, axis_size=self.n)
    return ensemble(self.hidden, 1)(x)[..., 0]


def sample_tanh_gaussian(mean: jax.Array, log_std: jax.Array,
                         key: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Reparameterised tanh-Gaussian sample and its log-prob.

  Args:
    mean, log_std: `[B, A]`.
  Returns:
    action `[B, A]` in (-1, 1) and log_prob `[B]` (with the tanh Jacobian).
  """
  std = jnp.exp(log_std)
  u = mean + std * jax.random.normal(key, mean.shape)
  action = jnp.tanh(u)
  logp = -0.5 * (((u - mean) / std) ** 2 + 2.0 * log_std + jnp.log(2.0 * jnp.pi))
  # log(1 - tanh(u)^2) written in a form that is stable for large |u|.
  logp = logp - 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
  return action, logp.sum(-1)


class ICM(nn.Module):
  """Intrinsic curiosity module (Pathak et al. 2017) for continuous actions.

  `phi`: obs `[B, O] -> [B, F]`; forward: `(phi(s) [B, F], a [B, A]) -> phi_hat(s') [B, F]`;
  inverse: `(phi(s), phi(s')) -> a_hat [B, A]` (tanh). The inverse loss is what makes the
  features carry action-relevant information (a forward loss alone collapses phi to 0).
  """

  hidden: Sequence[int]
  feature_dim: int
  action_size: int

  def setup(self) -> None:
    self.encoder = MLP(self.hidden, self.feature_dim)
    self.forward_model = MLP(self.hidden, self.feature_dim)
    self.inverse_model = MLP(self.hidden, self.action_size)

  def __call__(self, obs: jax.Array, action: jax.Array,
               next_obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Returns (phi(s') [B, F], predicted phi(s') [B, F], predicted action [B, A])."""
    f, f_next = self.encoder(obs), self.encoder(next_obs)
    pred_next = self.forward_model(jnp.concatenate([f, action], -1))
    pred_action = jnp.tanh(self.inverse_model(jnp.concatenate([f, f_next], -1)))
    return f_next, pred_next, pred_action
