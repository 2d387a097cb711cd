"""The PID Lagrangian multiplier (Stooke, Achiam and Abbeel 2020, "Responsive Safety in
RL by PID Lagrangian Methods") as OmniSafe 0.5.0 implements it (`common/pid_lagrange.py`):
the multiplier of `ppo-pid` and `trpo-pid`.

With the error `e = J_c - d` of the measured mean episode cost against the limit, each
update is

    I     <- max(0, I + ki e)                       integral
    P     <- a_p P + (1 - a_p) e                    proportional, on an EMA of the error
    D     <- a_d D + (1 - a_d) J_c                  an EMA of the cost itself
    dD    =  max(0, D - D_{k - delay})              its rise over `delay` updates
    lambda = max(0, kp P + I + kd dD)

`D_{k - delay}` is the EMA `delay` updates ago (0 before that many updates). Pure `init` /
`update` over a `PIDState`; the limit `d` and the integral's start come from the run's
`LagrangeConfig` (one cost limit), the gains from `PIDConfig`. A NaN `J_c` (no episode
finished) leaves the state unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from sgawp_jax.learners.lagrange import LagrangeConfig


@dataclass(frozen=True)
class PIDConfig:
  """Gains of the PID multiplier (OmniSafe's CPPOPID / TRPOPID defaults)."""

  kp: float = 0.1
  """Gain of the proportional term (per unit of smoothed episode-cost error)."""
  ki: float = 0.01
  """Gain of the integral term (per update and unit of error)."""
  kd: float = 0.01
  """Gain of the derivative term (per unit of smoothed cost rise over `d_delay` updates)."""
  d_delay: int = 10
  """Updates between the two smoothed costs whose difference is the derivative."""
  p_ema: float = 0.95
  """EMA rate of the error the proportional term sees (OmniSafe's pid_delta_p_ema_alpha)."""
  d_ema: float = 0.95
  """EMA rate of the cost the derivative term sees (pid_delta_d_ema_alpha)."""

  def validate(self) -> None:
    for k in ("kp", "ki", "kd"):
      if not getattr(self, k) >= 0:
        raise ValueError(f"pid.{k} must be >= 0, got {getattr(self, k)}")
    if self.d_delay < 1:
      raise ValueError(f"pid.d_delay must be >= 1, got {self.d_delay}")
    for k in ("p_ema", "d_ema"):
      if not 0.0 <= getattr(self, k) < 1.0:
        raise ValueError(f"pid.{k} must be in [0, 1), got {getattr(self, k)}")


@struct.dataclass
class PIDState:
  """`value`: `[]` the lambda applied; `integral`, `p`, `d`: `[]` the three terms' states;
  `history`: `[d_delay]` ring of past smoothed costs; `count`: `[]` int32 updates done."""

  value: jax.Array
  integral: jax.Array
  p: jax.Array
  d: jax.Array
  history: jax.Array
  count: jax.Array


def init(config: PIDConfig, lagrange: LagrangeConfig) -> PIDState:
  config.validate()
  lagrange.validate()
  z = jnp.zeros((), jnp.float32)
  return PIDState(value=z, integral=jnp.asarray(max(lagrange.init, 0.0), jnp.float32), p=z,
                  d=z, history=jnp.zeros((config.d_delay,), jnp.float32),
                  count=jnp.zeros((), jnp.int32))


def update(state: PIDState, episode_cost: jax.Array, config: PIDConfig,
           lagrange: LagrangeConfig) -> PIDState:
  """One PID step against the measured mean episode cost `J_c` (`[]`)."""
  err = episode_cost - lagrange.cost_limit
  integral = jnp.maximum(0.0, state.integral + config.ki * err)
  p = config.p_ema * state.p + (1.0 - config.p_ema) * err
  d = config.d_ema * state.d + (1.0 - config.d_ema) * episode_cost
  slot = state.count % config.d_delay  # holds the smoothed cost of `d_delay` updates ago
  rise = jnp.maximum(0.0, d - state.history[slot])
  value = jnp.clip(config.kp * p + integral + config.kd * rise, 0.0, lagrange.max_value)
  new = PIDState(value=value, integral=integral, p=p, d=d,
                 history=state.history.at[slot].set(d), count=state.count + 1)
  ok = jnp.isfinite(episode_cost)
  return jax.tree.map(lambda n, o: jnp.where(ok, n, o), new, state)
