"""Curiosity (Section 2.4): an ICM forward model on learned state features.

Forward error `e = 0.5 * ||f(phi(s), a) - phi(s')||^2`, computed on each sampled batch;
intrinsic reward `r_int = scale * e / m`, where `m` is a running (bias-corrected
exponential) mean of the ICM's batch-mean forward error, added to both learners'
rewards. Why normalise: the learned features shrink as the ICM trains, and the raw error
fell to ~1e-4-1e-3 on PointGoal (raw `0.01 * e` was ~1e-5 per step against a dense task
reward of ~0.03, i.e. curiosity had no effect); normalised, `scale` is the mean intrinsic
reward per step and the reward still ranks transitions by novelty. `normalize=False`
gives the raw `scale * e`. The ICM trains on the shared buffer with
`beta * forward + (1 - beta) * inverse` loss. When disabled, `intrinsic_reward` is 0 and
`update` does nothing, so the ablation compiles the same carry.

`stop_target_grad`: the forward loss sees `stop_gradient(phi(s'))`. Without it
the forward loss can lower itself by shrinking the encoder's output (the target moves
with the prediction); with it the encoder learns from the inverse loss and through the
forward model's input `phi(s)` only. The intrinsic reward is the same function either way.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from sgawp_jax.learners.buffer import Transition
from sgawp_jax.sgawp.config import CuriosityConfig
from sgawp_jax.learners.common import Spec, grad_step
from sgawp_jax.learners.networks import ICM


@struct.dataclass
class CuriosityState:
  params: dict
  opt: optax.OptState
  error_ema: jax.Array  # [] float32 running mean of the batch-mean forward error (biased)
  updates: jax.Array  # [] int32 ICM updates done (for the EMA's bias correction)
  config: CuriosityConfig = struct.field(pytree_node=False)
  spec: Spec = struct.field(pytree_node=False)


def _net(config: CuriosityConfig, spec: Spec) -> ICM:
  return ICM(config.hidden, config.feature_dim, spec.action_size)


def init(key: jax.Array, spec: Spec, config: CuriosityConfig) -> CuriosityState:
  if (config.feature_dim <= 0 or config.scale < 0 or not 0.0 <= config.forward_weight <= 1.0
      or not 0.0 < config.norm_rate <= 1.0):
    raise ValueError(f"bad curiosity config {config}")
  obs, act = jnp.zeros((1, spec.obs_size)), jnp.zeros((1, spec.action_size))
  params = _net(config, spec).init(key, obs, act, obs)
  return CuriosityState(params=params, opt=optax.adam(config.lr).init(params),
                        error_ema=jnp.zeros((), jnp.float32),
                        updates=jnp.zeros((), jnp.int32), config=config, spec=spec)


def mean_error(state: CuriosityState) -> jax.Array:
  """`[]` the bias-corrected running mean forward error (0 before the first update)."""
  decay = 1.0 - state.config.norm_rate
  correction = 1.0 - decay ** state.updates.astype(jnp.float32)
  return jnp.where(state.updates > 0, state.error_ema / jnp.maximum(correction, 1e-12), 0.0)


def _errors(params: dict, state: CuriosityState,
            batch: Transition) -> tuple[jax.Array, jax.Array]:
  """Per-transition forward error `[B]` and inverse error `[B]`."""
  f_next, pred_next, pred_action = _net(state.config, state.spec).apply(
      params, batch.obs, batch.action, batch.next_obs)
  if state.config.stop_target_grad:  # the inverse model still gets its own phi(s')
    f_next = jax.lax.stop_gradient(f_next)
  forward = 0.5 * jnp.sum((pred_next - f_next) ** 2, -1)
  inverse = 0.5 * jnp.sum((pred_action - batch.action) ** 2, -1)
  return forward, inverse


def intrinsic_reward(state: CuriosityState, batch: Transition) -> jax.Array:
  """`[B]` scaled forward-model error; zeros when curiosity is off."""
  if not state.config.enabled:
    return jnp.zeros_like(batch.reward)
  forward = jax.lax.stop_gradient(_errors(state.params, state, batch)[0])
  if not state.config.normalize:
    return state.config.scale * forward
  # No reward until the ICM has a running mean (the first update of the run).
  m = mean_error(state)
  return jnp.where(m > 0, state.config.scale * forward / jnp.maximum(m, 1e-12), 0.0)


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
  rate = state.config.norm_rate
  ema = (1.0 - rate) * state.error_ema + rate * jax.lax.stop_gradient(aux["icm_forward"])
  return state.replace(params=params, opt=opt, error_ema=ema,
                       updates=state.updates + 1), {"icm_loss": l, **aux}
