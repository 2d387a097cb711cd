"""Pieces shared by the SAC and DDPG learners: the spec, the (conservative) TD target,
soft target updates and one gradient step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax


@dataclass(frozen=True)
class Spec:
  """Static sizes of the learning problem."""

  obs_size: int
  action_size: int

  def __post_init__(self) -> None:
    if self.obs_size <= 0 or self.action_size <= 0:
      raise ValueError(f"obs_size and action_size must be positive, got {self}")


def td_target(reward: jax.Array, cost: jax.Array, terminated: jax.Array, next_value: jax.Array,
              *, gamma: float, cost_coef: float) -> jax.Array:
  """`y = r + gamma * (1 - terminated) * V'(s') - cost_coef * c`, all `[B]`.

  With `cost_coef = 1` this is the paper's conservative critic (eq. 3, Algorithm 2 line
  12); with 0 it is the plain target. Only `terminated` stops the bootstrap: a time-limit
  truncation still bootstraps from the final observation stored as `next_obs`.
  """
  return reward - cost_coef * cost + gamma * (1.0 - terminated.astype(jnp.float32)) * next_value


def soft_update(target: Any, online: Any, tau: float) -> Any:
  """Polyak average `tau * online + (1 - tau) * target`, leaf-wise."""
  return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def grad_step(loss_fn: Callable[..., tuple[jax.Array, Any]], params: Any, opt_state: Any,
              opt: optax.GradientTransformation, *args: Any) -> tuple[Any, Any, jax.Array, Any]:
  """One optimiser step on `loss_fn(params, *args) -> (loss, aux)`.

  Returns (new params, new opt state, loss, aux).
  """
  (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
  updates, opt_state = opt.update(grads, opt_state, params)
  return optax.apply_updates(params, updates), opt_state, loss, aux
