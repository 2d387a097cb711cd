"""DDPG (one critic, target actor and critic), optionally with the conservative critic of
Algorithm 2: `y = r + gamma (1 - term) Q'(s', mu'(s')) - c`.

Pure `init(key, spec, config) -> DDPGState` and `update(state, batch, key)`; `act` adds
Gaussian exploration noise unless deterministic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from sgawp_jax.buffer import Transition
from sgawp_jax.config import LearnerConfig
from sgawp_jax.learners.common import Spec, grad_step, soft_update, td_target
from sgawp_jax.networks import Critic, DeterministicActor

Params = dict


@struct.dataclass
class DDPGState:
  """Everything a DDPG learner carries. `config` and `spec` are static (not leaves)."""

  actor_params: Params
  critic_params: Params
  target_actor_params: Params
  target_critic_params: Params
  actor_opt: optax.OptState
  critic_opt: optax.OptState
  steps: jax.Array  # [] int32 updates done
  config: LearnerConfig = struct.field(pytree_node=False)
  spec: Spec = struct.field(pytree_node=False)


def _nets(config: LearnerConfig, spec: Spec) -> tuple[DeterministicActor, Critic]:
  return DeterministicActor(config.hidden, spec.action_size), Critic(config.hidden, n=1)


def _opts(config: LearnerConfig) -> tuple[optax.GradientTransformation, ...]:
  return optax.adam(config.actor_lr), optax.adam(config.critic_lr)


def init(key: jax.Array, spec: Spec, config: LearnerConfig) -> DDPGState:
  config.validate()
  actor, critic = _nets(config, spec)
  ka, kc = jax.random.split(key)
  obs, act = jnp.zeros((1, spec.obs_size)), jnp.zeros((1, spec.action_size))
  actor_params = actor.init(ka, obs)
  critic_params = critic.init(kc, obs, act)
  a_opt, c_opt = _opts(config)
  return DDPGState(actor_params=actor_params, critic_params=critic_params,
                   target_actor_params=actor_params, target_critic_params=critic_params,
                   actor_opt=a_opt.init(actor_params), critic_opt=c_opt.init(critic_params),
                   steps=jnp.zeros((), jnp.int32), config=config, spec=spec)


def act(state: DDPGState, obs: jax.Array, key: jax.Array,
        deterministic: bool = False) -> jax.Array:
  """`obs [B, O] -> action [B, A]`: `mu(s)` plus clipped Gaussian noise unless deterministic."""
  actor, _ = _nets(state.config, state.spec)
  action = actor.apply(state.actor_params, obs)
  if deterministic:
    return action
  noise = state.config.exploration_noise * jax.random.normal(key, action.shape)
  return jnp.clip(action + noise, -1.0, 1.0)


def critic_loss(critic_params: Params, state: DDPGState, batch: Transition,
                key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
  """`mean (y - Q(s, a))^2` against the (conservative) target of Algorithm 2, line 12-13."""
  cfg = state.config
  actor, critic = _nets(cfg, state.spec)
  next_action = actor.apply(state.target_actor_params, batch.next_obs)
  if cfg.target_noise > 0:  # optional TD3-style smoothing; off for the paper's DDPG
    noise = jnp.clip(cfg.target_noise * jax.random.normal(key, next_action.shape), -0.5, 0.5)
    next_action = jnp.clip(next_action + noise, -1.0, 1.0)
  next_q = critic.apply(state.target_critic_params, batch.next_obs, next_action)[0]
  y = td_target(batch.reward, batch.cost, batch.terminated, next_q, gamma=cfg.gamma,
                cost_coef=cfg.cost_coef if cfg.conservative else 0.0)
  q = critic.apply(critic_params, batch.obs, batch.action)[0]
  loss = jnp.mean((q - jax.lax.stop_gradient(y)) ** 2)
  return loss, {"q": q.mean(), "target": y.mean()}


def actor_loss(actor_params: Params, state: DDPGState, critic_params: Params,
               obs: jax.Array) -> tuple[jax.Array, None]:
  """Deterministic policy gradient: `-mean Q(s, mu(s))`."""
  actor, critic = _nets(state.config, state.spec)
  return -critic.apply(critic_params, obs, actor.apply(actor_params, obs))[0].mean(), None


def update(state: DDPGState, batch: Transition,
           key: jax.Array) -> tuple[DDPGState, dict[str, jax.Array]]:
  """One critic and actor step plus soft updates of both targets (Algorithm 2, 13-15)."""
  cfg = state.config
  a_opt, c_opt = _opts(cfg)
  critic_params, critic_opt, c_loss, c_aux = grad_step(
      critic_loss, state.critic_params, state.critic_opt, c_opt, state, batch, key)
  actor_params, actor_opt, a_loss, _ = grad_step(
      actor_loss, state.actor_params, state.actor_opt, a_opt, state, critic_params, batch.obs)
  new = state.replace(
      actor_params=actor_params, critic_params=critic_params,
      target_actor_params=soft_update(state.target_actor_params, actor_params, cfg.tau),
      target_critic_params=soft_update(state.target_critic_params, critic_params, cfg.tau),
      actor_opt=actor_opt, critic_opt=critic_opt, steps=state.steps + 1)
  return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q": c_aux["q"]}
