"""Curiosity (Section 2.4): an ICM forward model on learned state features.

Intrinsic reward `r_int = scale * 0.5 * ||f(phi(s), a) - phi(s')||^2`, computed on each
sampled batch and added to both learners' rewards. The ICM trains on the shared buffer with
`beta * forward + (1 - beta) * inverse` loss. When disabled, `intrinsic_reward` is 0 and
`update` does nothing, so the ablation compiles the same carry.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from sgawp_jax.buffer import Transition
from sgawp_jax.config import CuriosityConfig
from sgawp_jax.learners.common import Spec, grad_step
from sgawp_jax.networks import ICM


@struct.dataclass
class CuriosityState:
  params: dict
  opt: optax.OptState
  config: CuriosityConfig = struct.field(pytree_node=False)
  spec: Spec = struct.field(pytree_node=False)


def _net(config: CuriosityConfig, spec: Spec) -> ICM:
  return ICM(config.hidden, config.feature_dim, spec.action_size)


def init(key: jax.Array, spec: Spec, config: CuriosityConfig) -> CuriosityState:
  if config.feature_dim <= 0 or config.scale < 0 or not 0.0 <= config.forward_weight <= 1.0:
    raise ValueError(f"bad curiosity config {config}")
  obs, act = jnp.zeros((1, spec.obs_size)), jnp.zeros((1, spec.action_size))
  params = _net(config, spec).init(key, obs, act, obs)
  return CuriosityState(params=params, opt=optax.adam(config.lr).init(params),
                        config=config, spec=spec)


def _errors(params: dict, state: CuriosityState,
            batch: Transition) -> tuple[jax.Array, jax.Array]:
  """Per-transition forward error `[B]` and inverse error `[B]`."""
  f_next, pred_next, pred_action = _net(state.config, state.spec).apply(
      params, batch.obs, batch.action, batch.next_obs)
  forward = 0.5 * jnp.sum((pred_next - f_next) ** 2, -1)
  inverse = 0.5 * jnp.sum((pred_action - batch.action) ** 2, -1)
  return forward, inverse


def intrinsic_reward(state: CuriosityState, batch: Transition) -> jax.Array:
  """`[B]` scaled forward-model error; zeros when curiosity is off."""
  if not state.config.enabled:
    return jnp.zeros_like(batch.reward)
  forward, _ = _errors(state.params, state, batch)
  return state.config.scale * jax.lax.stop_gradient(forward)


def loss(params: dict, state: CuriosityState,
         batch: Transition) -> tuple[jax.Array, dict[str, jax.Array]]:
  forward, inverse = _errors(params, state, batch)
  beta = state.config.forward_weight
  return beta * forward.mean() + (1 - beta) * inverse.mean(), {"icm_forward": forward.mean()}


def update(state: CuriosityState,
           batch: Transition) -> tuple[CuriosityState, dict[str, jax.Array]]:
  """One Adam step on the ICM loss (a no-op when curiosity is off)."""
  if not state.config.enabled:
    return state, {"icm_loss": jnp.zeros(()), "icm_forward": jnp.zeros(())}
  params, opt, l, aux = grad_step(loss, state.params, state.opt,
                                  optax.adam(state.config.lr), state, batch)
  return state.replace(params=params, opt=opt), {"icm_loss": l, **aux}
