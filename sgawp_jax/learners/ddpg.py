"""DDPG (one critic, target actor and critic), optionally with the conservative critic of
Algorithm 2: `y = r + gamma (1 - term) Q'(s', mu'(s')) - c`, or with a cost critic for
DDPG-Lag: `Q_c` learns `c + gamma (1 - term) Q_c'(s', mu'(s'))` and the actor maximises
`Q_r - lambda Q_c` for a multiplier lambda given to `update`.

Pure `init(key, spec, config, cost_critic=False) -> DDPGState` and `update(state, batch,
key, multiplier=None)`; `act` adds Gaussian exploration noise unless deterministic.
Without the cost critic every program and result is what it was before it existed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from sgawp_jax.learners.buffer import Transition
from sgawp_jax.learners.config import LearnerConfig
from sgawp_jax.learners import common
from sgawp_jax.learners.common import Spec, grad_step, soft_update
from sgawp_jax.learners.networks import Critic, DeterministicActor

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
  # DDPG-Lag only (None, i.e. no leaves, otherwise): one cost critic, its target, its Adam.
  cost_critic_params: Params | None = None
  target_cost_critic_params: Params | None = None
  cost_critic_opt: optax.OptState | None = None


def _nets(config: LearnerConfig, spec: Spec) -> tuple[DeterministicActor, Critic]:
  n = 2 if config.twin_critics else 1
  return DeterministicActor(config.hidden, spec.action_size), Critic(config.hidden, n=n)


def _opts(config: LearnerConfig) -> tuple[optax.GradientTransformation, ...]:
  return (common.adam(config.actor_lr, config.max_grad_norm),
          common.adam(config.critic_lr, config.max_grad_norm))


def init(key: jax.Array, spec: Spec, config: LearnerConfig,
         cost_critic: bool = False) -> DDPGState:
  """A fresh learner; `cost_critic=True` adds the cost critic of DDPG-Lag."""
  config.validate()
  actor, critic = _nets(config, spec)
  ka, kc = jax.random.split(key)
  obs, act = jnp.zeros((1, spec.obs_size)), jnp.zeros((1, spec.action_size))
  actor_params = actor.init(ka, obs)
  critic_params = critic.init(kc, obs, act)
  a_opt, c_opt = _opts(config)
  extra = {}
  if cost_critic:  # its own key: the other params are drawn exactly as without it
    qc, qc_opt = common.init_cost_critic(jax.random.fold_in(key, 1), spec, config.hidden, c_opt,
                                        config.pessimistic_cost)
    extra = dict(cost_critic_params=qc, target_cost_critic_params=qc, cost_critic_opt=qc_opt)
  return DDPGState(actor_params=actor_params, critic_params=critic_params,
                   target_actor_params=actor_params, target_critic_params=critic_params,
                   actor_opt=a_opt.init(actor_params), critic_opt=c_opt.init(critic_params),
                   steps=jnp.zeros((), jnp.int32), config=config, spec=spec, **extra)


def act(state: DDPGState, obs: jax.Array, key: jax.Array,
        deterministic: bool = False) -> jax.Array:
  """`obs [B, O] -> action [B, A]`: `mu(s)` plus clipped Gaussian noise unless deterministic."""
  actor, _ = _nets(state.config, state.spec)
  action = actor.apply(state.actor_params, obs)
  if deterministic:
    return action
  noise = state.config.exploration_noise * jax.random.normal(key, action.shape)
  return jnp.clip(action + noise, -1.0, 1.0)


def proposals(state: DDPGState, obs: jax.Array, z: jax.Array) -> jax.Array:
  """Candidate actions `[K, B, A]` = `clip(mu(s) + sigma z)` for standard normal `z [K, B, A]`
  (`z = 0`: `mu(s)`), sigma the exploration noise (at least 0.1, so the candidates differ).
  The shield's choices (`sgawp_jax.sgawp.shield`)."""
  actor, _ = _nets(state.config, state.spec)
  sigma = max(state.config.exploration_noise, 0.1)
  return jnp.clip(actor.apply(state.actor_params, obs)[None] + sigma * z, -1.0, 1.0)


def q_value(state: DDPGState, obs: jax.Array, action: jax.Array) -> jax.Array:
  """`Q(s, a)` `[B]` of the reward critic."""
  _, critic = _nets(state.config, state.spec)
  return critic.apply(state.critic_params, obs, action)[0]


cost_value = common.cost_value


def _next_action(state: DDPGState, next_obs: jax.Array, key: jax.Array) -> jax.Array:
  """`mu'(s')` `[B, A]` of the target actor, smoothed when `target_noise > 0`."""
  cfg = state.config
  actor, _ = _nets(cfg, state.spec)
  next_action = actor.apply(state.target_actor_params, next_obs)
  if cfg.target_noise > 0:  # optional TD3-style smoothing; off for the paper's DDPG
    noise = jnp.clip(cfg.target_noise * jax.random.normal(key, next_action.shape), -0.5, 0.5)
    next_action = jnp.clip(next_action + noise, -1.0, 1.0)
  return next_action


def critic_loss(critic_params: Params, state: DDPGState, batch: Transition,
                key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
  """`mean (y - Q(s, a))^2` against the (conservative) target of Algorithm 2, line 12-13;
  with `twin_critics` (TD3) the sum of both critics' losses against the min of their
  targets."""
  cfg = state.config
  _, critic = _nets(cfg, state.spec)
  next_action = _next_action(state, batch.next_obs, key)
  next_q = critic.apply(state.target_critic_params, batch.next_obs, next_action).min(0)
  y = common.reward_target(batch, next_q, cfg)
  q = critic.apply(critic_params, batch.obs, batch.action)  # [n, B]
  loss = jnp.mean((q - jax.lax.stop_gradient(y)[None]) ** 2, axis=-1).sum()  # sum over critics
  return loss, {"q": q[0].mean(), "target": y.mean()}


def cost_critic_loss(cost_critic_params: Params, state: DDPGState, batch: Transition,
                     key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Cost critic TD loss at the reward critic's next action `mu'(s')` (same `key`)."""
  return common.cost_critic_loss(cost_critic_params, state.target_cost_critic_params,
                                 state.config.hidden, batch,
                                 _next_action(state, batch.next_obs, key),
                                 common.cost_gamma(state.config), state.config.pessimistic_cost,
                                 state.config.cost_min_candidates, key)


def objective(state: DDPGState, critic_params: Params, obs: jax.Array, action: jax.Array,
              cost_critic_params: Params | None = None, multiplier: jax.Array | float = 0.0,
              reward_q: common.RewardQ | None = None) -> jax.Array:
  """The actor's value of `action` `[B, A]` at `obs` `[B, O]`, `[B]`: `Q(s, a)` (or
  `reward_q`), minus `multiplier * Q_c(s, a)` with a cost critic."""
  _, critic = _nets(state.config, state.spec)
  q = critic.apply(critic_params, obs, action)[0] if reward_q is None else reward_q(obs, action)
  return common.minus_cost(q, state.config, cost_critic_params, obs, action, multiplier)


def actor_loss(actor_params: Params, state: DDPGState, critic_params: Params, obs: jax.Array,
               cost_critic_params: Params | None = None,
               multiplier: jax.Array | float = 0.0,
               guide: jax.Array | None = None,
               reward_q: common.RewardQ | None = None,
               guide_mask: jax.Array | None = None) -> tuple[jax.Array, None]:
  """Deterministic policy gradient: `-mean Q(s, mu(s))`.

  With `cost_critic_params` (DDPG-Lag): `-mean [Q(s, mu(s)) - multiplier * Q_c(s, mu(s))]`,
  multiplier `[]` (the Q part divided by `1 + multiplier` with
  `config.normalize_multiplier`, the whole loss with `config.scale_actor_loss`). With
  `guide` `[B, A]`: plus `guide_weight * mean m ||mu(s) - guide||^2`, `m` the `[B]`
  `guide_mask` (ones if None).
  With `reward_q` (`(obs [B, O], action [B, A]) -> [B]`, another learner's critic): it
  replaces `Q` in the objective (this learner's critic still trains).
  """
  actor, _ = _nets(state.config, state.spec)
  action = actor.apply(actor_params, obs)
  loss = -objective(state, critic_params, obs, action, cost_critic_params, multiplier,
                    reward_q).mean()
  if guide is not None:
    loss = loss + common.guide_loss(action, guide, state.config.guide_weight, guide_mask)
  if state.config.scale_actor_loss and cost_critic_params is not None:
    loss = loss / (1.0 + multiplier)
  return loss, None


def update(state: DDPGState, batch: Transition, key: jax.Array,
           multiplier: jax.Array | None = None, guide: jax.Array | None = None,
           reward_q: common.RewardQ | None = None) -> tuple[DDPGState, dict[str, jax.Array]]:
  """One critic and actor step plus soft updates of both targets (Algorithm 2, 13-15);
  the actor and targets only on every `config.policy_delay`-th call.

  Args:
    batch: `Transition` with leaves `[B, ...]`.
    multiplier: `[]` lambda >= 0 of the actor objective `Q_r - lambda Q_c`; used (and then
      None means 0) only by a learner with a cost critic, which also takes a cost-critic
      step on `batch.cost` before the actor step.
    guide: `[B, A]` guide actions for `batch.obs` (the actor's guide term), or None;
      with `config.guide_gate` the term is masked by `common.guide_gate` at this step's
      critics, and the accepted share is the metric `guide_accept`.
    reward_q: the actor's reward critic `(obs [B, O], action [B, A]) -> [B]` in place of
      its own (gradients reach the action only), or None.
  """
  cfg = state.config
  a_opt, c_opt = _opts(cfg)
  critic_params, critic_opt, c_loss, c_aux = grad_step(
      critic_loss, state.critic_params, state.critic_opt, c_opt, state, batch, key)
  cost, cost_metrics = {}, {}  # new cost-critic fields and their metrics (DDPG-Lag only)
  lam, cost_params = 0.0, None
  if state.cost_critic_params is not None:
    cost, cost_metrics = common.cost_critic_step(cost_critic_loss, state, batch, key, c_opt,
                                                 cfg.tau)
    lam = jax.lax.stop_gradient(jnp.zeros(()) if multiplier is None else multiplier)
    cost_params = cost["cost_critic_params"]
  mask, gate_metrics = None, {}
  if guide is not None and cfg.guide_gate:
    actor, _ = _nets(cfg, state.spec)
    mask = common.guide_gate(
        lambda a: objective(state, critic_params, batch.obs, a, cost_params, lam, reward_q),
        actor.apply(state.actor_params, batch.obs), guide)
    gate_metrics = {"guide_accept": mask.mean()}
  actor_params, actor_opt, a_loss, _ = grad_step(
      actor_loss, state.actor_params, state.actor_opt, a_opt, state, critic_params, batch.obs,
      cost_params, lam, guide, reward_q, mask)
  targets = (soft_update(state.target_actor_params, actor_params, cfg.tau),
             soft_update(state.target_critic_params, critic_params, cfg.tau))
  if cfg.policy_delay > 1:  # the actor and the targets move every policy_delay-th call
    do = common.actor_due(state.steps, cfg.policy_delay)
    actor_params, actor_opt, targets = common.delayed(
        do, (actor_params, actor_opt, targets),
        (state.actor_params, state.actor_opt,
         (state.target_actor_params, state.target_critic_params)))
    if cost:
      cost["target_cost_critic_params"] = common.delayed(
          do, cost["target_cost_critic_params"], state.target_cost_critic_params)
  new = state.replace(
      actor_params=actor_params, critic_params=critic_params, target_actor_params=targets[0],
      target_critic_params=targets[1], actor_opt=actor_opt, critic_opt=critic_opt,
      steps=state.steps + 1, **cost)
  return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q": c_aux["q"], **cost_metrics,
               **gate_metrics}
