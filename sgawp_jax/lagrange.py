"""The Lagrange multiplier of the constrained baselines (PPO-Lag, TRPO-Lag, SAC-Lag,
DDPG-Lag), one implementation for all of them.

The constrained problem `max J_r  s.t.  J_c <= d` becomes `min_{lambda >= 0} max_pi
J_r - lambda (J_c - d)`. The multiplier descends on `-lambda (J_c - d)` with Adam and is
projected onto `lambda >= 0` after each step (OmniSafe's `Lagrange`: init 0.001, lr 0.035),
so it rises while the measured episode cost `J_c` is above the limit `d` and decays to 0
below it. Pure `init` / `update` over a `LagrangeState`; the config is static.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct


@dataclass(frozen=True)
class LagrangeConfig:
  """The multiplier's settings (OmniSafe's on-policy defaults)."""

  cost_limit: float = 25.0
  """d: the allowed episode cost (per episode of the env's length, 1000 steps)."""
  init: float = 0.001
  """lambda at the start."""
  lr: float = 0.035
  """Adam learning rate of lambda."""
  max_value: float = 100.0
  """Upper clip of lambda (keeps A_r - lambda A_c finite when the cost never drops)."""

  def validate(self) -> None:
    if self.cost_limit < 0:
      raise ValueError(f"cost_limit must be >= 0, got {self.cost_limit}")
    if self.init < 0:
      raise ValueError(f"the multiplier's init must be >= 0, got {self.init}")
    if self.lr <= 0:
      raise ValueError(f"the multiplier's lr must be positive, got {self.lr}")
    if self.max_value <= 0:
      raise ValueError(f"max_value must be positive, got {self.max_value}")


@struct.dataclass
class LagrangeState:
  """`value`: `[]` lambda >= 0; `opt`: Adam state of lambda."""

  value: jax.Array
  opt: optax.OptState


def _opt(config: LagrangeConfig) -> optax.GradientTransformation:
  return optax.adam(config.lr)


def init(config: LagrangeConfig) -> LagrangeState:
  config.validate()
  value = jnp.asarray(config.init, jnp.float32)
  return LagrangeState(value=value, opt=_opt(config).init(value))


def update(state: LagrangeState, episode_cost: jax.Array,
           config: LagrangeConfig) -> LagrangeState:
  """One step of lambda against the measured mean episode cost `J_c` (`[]`).

  The gradient of `-lambda (J_c - d)` is `-(J_c - d)`: lambda grows when `J_c > d`.
  A NaN `episode_cost` (no episode finished yet) leaves the state unchanged.
  """
  grad = -(episode_cost - config.cost_limit)
  upd, opt = _opt(config).update(grad, state.opt, state.value)
  value = jnp.clip(optax.apply_updates(state.value, upd), 0.0, config.max_value)
  ok = jnp.isfinite(episode_cost)
  return LagrangeState(value=jnp.where(ok, value, state.value),
                       opt=jax.tree.map(lambda n, o: jnp.where(ok, n, o), opt, state.opt))
