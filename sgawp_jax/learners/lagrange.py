"""The Lagrange multiplier of the constrained baselines (PPO-Lag, TRPO-Lag, SAC-Lag,
DDPG-Lag), one implementation for all of them.

The constrained problem `max J_r  s.t.  J_c <= d` becomes `min_{lambda >= 0} max_pi
J_r - lambda (J_c - d)`. The multiplier descends on `-lambda (J_c - d)` with Adam and is
projected onto `lambda >= 0` after each step (OmniSafe's `Lagrange`: init 0.001, lr 0.035),
so it rises while the measured episode cost `J_c` is above the limit `d` and decays to 0
below it. Pure `init` / `update` over a `LagrangeState`; the config is static.

With `kp > 0` the multiplier applied is a PI controller's output (Stooke et al. 2020,
"Responsive Safety in RL by PID Lagrangian Methods"): `lambda = clip(I + kp (J_c - d), 0,
max_value)`, the Adam-driven value above as the integral term `I`. The proportional term
answers a violation at once and in proportion to its size, where the integral alone
answers in steps of ~lr whatever the size and keeps rising through the policy's lag in
responding, so it overshoots; the overshoot is what makes the cost swing. With `kp = 0`
the state has no `integral` leaf and everything is as before (old checkpoints restore).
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
  kp: float = 0.0
  """Proportional gain per unit of episode cost over the limit: lambda = I + kp (J_c - d),
  projected onto [0, max_value]. 0: the plain Adam multiplier."""

  def validate(self) -> None:
    if self.cost_limit < 0:
      raise ValueError(f"cost_limit must be >= 0, got {self.cost_limit}")
    if self.init < 0:
      raise ValueError(f"the multiplier's init must be >= 0, got {self.init}")
    if self.lr <= 0:
      raise ValueError(f"the multiplier's lr must be positive, got {self.lr}")
    if self.max_value <= 0:
      raise ValueError(f"max_value must be positive, got {self.max_value}")
    if self.kp < 0:
      raise ValueError(f"the multiplier's kp must be >= 0, got {self.kp}")


@struct.dataclass
class LagrangeState:
  """`value`: `[]` the lambda >= 0 applied; `opt`: Adam state of the integral term;
  `integral`: `[]` that term (None, no leaf, when `kp = 0`: then it is `value`)."""

  value: jax.Array
  opt: optax.OptState
  integral: jax.Array | None = None


def _opt(config: LagrangeConfig) -> optax.GradientTransformation:
  return optax.adam(config.lr)


def init(config: LagrangeConfig) -> LagrangeState:
  config.validate()
  value = jnp.asarray(config.init, jnp.float32)
  return LagrangeState(value=value, opt=_opt(config).init(value),
                       integral=value if config.kp > 0 else None)


def update(state: LagrangeState, episode_cost: jax.Array,
           config: LagrangeConfig) -> LagrangeState:
  """One step of lambda against the measured mean episode cost `J_c` (`[]`).

  The gradient of `-lambda (J_c - d)` is `-(J_c - d)`: lambda grows when `J_c > d`.
  With `kp > 0` that step moves the integral term and `value` adds `kp (J_c - d)` to it.
  A NaN `episode_cost` (no episode finished yet) leaves the state unchanged.
  """
  err = episode_cost - config.cost_limit
  integral = state.value if state.integral is None else state.integral
  upd, opt = _opt(config).update(-err, state.opt, integral)
  integral_new = jnp.clip(optax.apply_updates(integral, upd), 0.0, config.max_value)
  value = (integral_new if state.integral is None
           else jnp.clip(integral_new + config.kp * err, 0.0, config.max_value))
  ok = jnp.isfinite(episode_cost)
  keep = lambda n, o: jnp.where(ok, n, o)
  return LagrangeState(value=keep(value, state.value), opt=jax.tree.map(keep, opt, state.opt),
                       integral=None if state.integral is None else keep(integral_new,
                                                                         state.integral))


@struct.dataclass
class CostWindow:
  """Costs of the last W finished episodes of one seed: `costs [W]` (ring filled from
  slot 0), `count []` int32 episodes seen in all."""

  costs: jax.Array
  count: jax.Array

  def add(self, cost: jax.Array, done: jax.Array) -> "CostWindow":
    """Writes `cost [N]` where `done [N]`; if more than W finish at once, the last W."""
    w = self.costs.shape[0]
    rank = jnp.cumsum(done.astype(jnp.int32)) - 1
    n = done.sum(dtype=jnp.int32)
    # Only the last W are written: a scatter with repeated slots has no defined order.
    keep = done & (rank >= n - w)
    slot = jnp.where(keep, (self.count + rank) % w, w)  # w is out of range: dropped
    return CostWindow(costs=self.costs.at[slot].set(cost, mode="drop"), count=self.count + n)

  def mean(self) -> jax.Array:
    """`[]` mean of the stored costs; NaN before the first episode."""
    valid = jnp.arange(self.costs.shape[0]) < self.count
    n = valid.sum()
    return jnp.where(n > 0, jnp.where(valid, self.costs, 0.0).sum() / jnp.maximum(n, 1), jnp.nan)
