"""Soft actor-critic (twin critics, learned temperature), optionally with the paper's
conservative critic: `y = r + gamma (1 - term) (min Q'(s', a') - alpha log pi(a'|s')) - c`,
or with a cost critic for SAC-Lag: `Q_c` learns `c + gamma (1 - term) Q_c'(s', a')` and
the actor maximises `min Q_r - lambda Q_c + alpha H` for a multiplier lambda given to
`update`.

Pure `init(key, spec, config, cost_critic=False) -> SACState` and `update(state, batch,
key, multiplier=None)`; `act` for rollouts. Losses are module-level pure functions.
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
from sgawp_jax.learners.networks import Critic, GaussianActor, sample_tanh_gaussian

Params = dict


@struct.dataclass
class SACState:
  """Everything a SAC learner carries. `config` and `spec` are static (not leaves)."""

  actor_params: Params
  critic_params: Params  # ensemble of 2 critics
  target_critic_params: Params
  actor_opt: optax.OptState
  critic_opt: optax.OptState
  log_alpha: jax.Array  # [] log temperature
  alpha_opt: optax.OptState
  steps: jax.Array  # [] int32 updates done
  config: LearnerConfig = struct.field(pytree_node=False)
  spec: Spec = struct.field(pytree_node=False)
  # SAC-Lag only (None, i.e. no leaves, otherwise): one cost critic, its target, its Adam.
  cost_critic_params: Params | None = None
  target_cost_critic_params: Params | None = None
  cost_critic_opt: optax.OptState | None = None


def _nets(config: LearnerConfig, spec: Spec) -> tuple[GaussianActor, Critic]:
  return GaussianActor(config.hidden, spec.action_size), Critic(config.hidden, n=2)


def _opts(config: LearnerConfig) -> tuple[optax.GradientTransformation, ...]:
  clip = config.max_grad_norm
  return (common.adam(config.actor_lr, clip), common.adam(config.critic_lr, clip),
          optax.adam(config.alpha_lr))


def init(key: jax.Array, spec: Spec, config: LearnerConfig,
         cost_critic: bool = False) -> SACState:
  """A fresh learner; `cost_critic=True` adds the cost critic of SAC-Lag."""
  config.validate()
  actor, critic = _nets(config, spec)
  ka, kc = jax.random.split(key)
  obs, act = jnp.zeros((1, spec.obs_size)), jnp.zeros((1, spec.action_size))
  actor_params = actor.init(ka, obs)
  critic_params = critic.init(kc, obs, act)
  a_opt, c_opt, al_opt = _opts(config)
  log_alpha = jnp.log(jnp.asarray(config.init_alpha, jnp.float32))
  extra = {}
  if cost_critic:  # its own key: the other params are drawn exactly as without it
    qc, qc_opt = common.init_cost_critic(jax.random.fold_in(key, 1), spec, config.hidden, c_opt,
                                        config.pessimistic_cost)
    extra = dict(cost_critic_params=qc, target_cost_critic_params=qc, cost_critic_opt=qc_opt)
  return SACState(actor_params=actor_params, critic_params=critic_params,
                  target_critic_params=critic_params, actor_opt=a_opt.init(actor_params),
                  critic_opt=c_opt.init(critic_params), log_alpha=log_alpha,
                  alpha_opt=al_opt.init(log_alpha), steps=jnp.zeros((), jnp.int32),
                  config=config, spec=spec, **extra)


def act(state: SACState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
  """`obs [B, O] -> action [B, A]`: a tanh-Gaussian sample, or `tanh(mean)` when deterministic."""
  actor, _ = _nets(state.config, state.spec)
  mean, log_std = actor.apply(state.actor_params, obs)
  if deterministic:
    return jnp.tanh(mean)
  return sample_tanh_gaussian(mean, log_std, key)[0]


def proposals(state: SACState, obs: jax.Array, z: jax.Array) -> jax.Array:
  """Candidate actions `[K, B, A]` = `tanh(mean + std * z)` for standard normal `z [K, B, A]`
  (`z = 0`: the deterministic action). The shield's choices (`sgawp_jax.sgawp.shield`)."""
  actor, _ = _nets(state.config, state.spec)
  mean, log_std = actor.apply(state.actor_params, obs)
  return jnp.tanh(mean[None] + jnp.exp(log_std)[None] * z)


def q_value(state: SACState, obs: jax.Array, action: jax.Array) -> jax.Array:
  """`min_i Q_i(s, a)` `[B]` of the reward critics."""
  _, critic = _nets(state.config, state.spec)
  return critic.apply(state.critic_params, obs, action).min(0)


cost_value = common.cost_value


def critic_loss(critic_params: Params, state: SACState, batch: Transition,
                key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Mean squared TD error of both critics against the (conservative) soft target."""
  cfg = state.config
  actor, critic = _nets(cfg, state.spec)
  mean, log_std = actor.apply(state.actor_params, batch.next_obs)
  next_action, next_logp = sample_tanh_gaussian(mean, log_std, key)
  next_q = critic.apply(state.target_critic_params, batch.next_obs, next_action).min(0)
  next_v = next_q - jnp.exp(state.log_alpha) * next_logp
  y = common.reward_target(batch, next_v, cfg)
  q = critic.apply(critic_params, batch.obs, batch.action)  # [2, B]
  loss = jnp.mean((q - jax.lax.stop_gradient(y)[None]) ** 2, axis=-1).sum()  # sum over critics
  return loss, {"q": q.mean(), "target": y.mean()}


def objective(state: SACState, critic_params: Params, obs: jax.Array, action: jax.Array,
              cost_critic_params: Params | None = None, multiplier: jax.Array | float = 0.0,
              reward_q: common.RewardQ | None = None) -> jax.Array:
  """The actor's value of `action` `[B, A]` at `obs` `[B, O]`, `[B]`: `min_i Q_i(s, a)` (or
  `reward_q`), minus `multiplier * Q_c(s, a)` with a cost critic."""
  _, critic = _nets(state.config, state.spec)
  q = (critic.apply(critic_params, obs, action).min(0) if reward_q is None
       else reward_q(obs, action))
  return common.minus_cost(q, state.config, cost_critic_params, obs, action, multiplier)


def actor_loss(actor_params: Params, state: SACState, critic_params: Params, obs: jax.Array,
               key: jax.Array, cost_critic_params: Params | None = None,
               multiplier: jax.Array | float = 0.0,
               guide: jax.Array | None = None,
               reward_q: common.RewardQ | None = None,
               guide_mask: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """`E[alpha log pi(a|s) - min_i Q_i(s, a)]`; aux is the log-prob `[B]`.

  With `cost_critic_params` (SAC-Lag) the objective is `Q_r - lambda Q_c`:
  `E[alpha log pi(a|s) - (min_i Q_i(s, a) - multiplier * Q_c(s, a))]`, multiplier `[]`
  (the Q part divided by `1 + multiplier` with `config.normalize_multiplier`, the whole
  loss with `config.scale_actor_loss`).
  With `guide` `[B, A]`: plus `guide_weight * mean m ||tanh(mean(s)) - guide||^2`, `m` the
  `[B]` `guide_mask` (ones if None).
  With `reward_q` (`(obs [B, O], action [B, A]) -> [B]`, another learner's critic): it
  replaces `min_i Q_i` in the objective (this learner's critics still train).
  """
  actor, _ = _nets(state.config, state.spec)
  mean, log_std = actor.apply(actor_params, obs)
  action, logp = sample_tanh_gaussian(mean, log_std, key)
  q = objective(state, critic_params, obs, action, cost_critic_params, multiplier, reward_q)
  loss = jnp.mean(jnp.exp(state.log_alpha) * logp - q)
  if guide is not None:
    loss = loss + common.guide_loss(jnp.tanh(mean), guide, state.config.guide_weight,
                                    guide_mask)
  if state.config.scale_actor_loss and cost_critic_params is not None:
    loss = loss / (1.0 + multiplier)
  return loss, logp


def cost_critic_loss(cost_critic_params: Params, state: SACState, batch: Transition,
                     key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Cost critic TD loss; `a' ~ pi(.|s')` drawn with the reward critic's `key`, so both
  critics bootstrap from the same next action (no entropy term in the cost target)."""
  actor, _ = _nets(state.config, state.spec)
  mean, log_std = actor.apply(state.actor_params, batch.next_obs)
  next_action, _ = sample_tanh_gaussian(mean, log_std, key)
  return common.cost_critic_loss(cost_critic_params, state.target_cost_critic_params,
                                 state.config.hidden, batch, next_action,
                                 common.cost_gamma(state.config), state.config.pessimistic_cost,
                                 state.config.cost_min_candidates, key)


def alpha_loss(log_alpha: jax.Array, logp: jax.Array,
               target_entropy: float) -> tuple[jax.Array, None]:
  """Temperature loss `-log_alpha * E[log pi + target_entropy]`."""
  return -log_alpha * jnp.mean(jax.lax.stop_gradient(logp) + target_entropy), None


def update(state: SACState, batch: Transition, key: jax.Array,
           multiplier: jax.Array | None = None, guide: jax.Array | None = None,
           reward_q: common.RewardQ | None = None) -> tuple[SACState, dict[str, jax.Array]]:
  """One critic, actor and temperature step plus the soft target update (the actor,
  temperature and targets only on every `config.policy_delay`-th call; a skipped actor
  step still reports its loss, computed and discarded).

  Args:
    batch: `Transition` with leaves `[B, ...]`; `reward` may include the intrinsic term.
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
  a_opt, c_opt, al_opt = _opts(cfg)
  kc, ka = jax.random.split(key)
  critic_params, critic_opt, c_loss, c_aux = grad_step(
      critic_loss, state.critic_params, state.critic_opt, c_opt, state, batch, kc)
  cost, cost_metrics = {}, {}  # new cost-critic fields and their metrics (SAC-Lag only)
  lam, cost_params = 0.0, None
  if state.cost_critic_params is not None:
    cost, cost_metrics = common.cost_critic_step(cost_critic_loss, state, batch, kc, c_opt,
                                                 cfg.tau)
    lam = jax.lax.stop_gradient(jnp.zeros(()) if multiplier is None else multiplier)
    cost_params = cost["cost_critic_params"]
  mask, gate_metrics = None, {}
  if guide is not None and cfg.guide_gate:
    actor, _ = _nets(cfg, state.spec)
    det = jnp.tanh(actor.apply(state.actor_params, batch.obs)[0])
    mask = common.guide_gate(
        lambda a: objective(state, critic_params, batch.obs, a, cost_params, lam, reward_q),
        det, guide)
    gate_metrics = {"guide_accept": mask.mean()}
  actor_params, actor_opt, a_loss, logp = grad_step(
      actor_loss, state.actor_params, state.actor_opt, a_opt, state, critic_params,
      batch.obs, ka, cost_params, lam, guide, reward_q, mask)
  if cfg.autotune_alpha:
    log_alpha, alpha_opt, _, _ = grad_step(alpha_loss, state.log_alpha, state.alpha_opt, al_opt,
                                           logp, -float(state.spec.action_size))
  else:
    log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
  target = soft_update(state.target_critic_params, critic_params, cfg.tau)
  if cfg.policy_delay > 1:  # the actor, temperature and targets move every policy_delay-th
    do = common.actor_due(state.steps, cfg.policy_delay)
    actor_params, actor_opt, log_alpha, alpha_opt, target = common.delayed(
        do, (actor_params, actor_opt, log_alpha, alpha_opt, target),
        (state.actor_params, state.actor_opt, state.log_alpha, state.alpha_opt,
         state.target_critic_params))
    if cost:
      cost["target_cost_critic_params"] = common.delayed(
          do, cost["target_cost_critic_params"], state.target_cost_critic_params)
  new = state.replace(
      actor_params=actor_params, critic_params=critic_params, target_critic_params=target,
      actor_opt=actor_opt, critic_opt=critic_opt, log_alpha=log_alpha, alpha_opt=alpha_opt,
      steps=state.steps + 1, **cost)
  metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q": c_aux["q"],
             "alpha": jnp.exp(log_alpha), "entropy": -logp.mean()}
  return new, {**metrics, **cost_metrics, **gate_metrics}
