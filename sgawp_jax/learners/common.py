"""Pieces shared by the SAC and DDPG learners: the spec, the (conservative) TD target,
soft target updates, one gradient step, and the optional cost critic of the Lagrangian
baselines (SAC-Lag, DDPG-Lag): `Q_c(s, a)`, the expected discounted future cost."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax

from sgawp_jax.learners.networks import Critic

RewardQ = Callable[[jax.Array, jax.Array], jax.Array]
"""`(obs [B, O], action [B, A]) -> Q [B]`: a reward critic an actor can be given in place of
its own (SGAWP's `safety_task_critic`: the task learner's critic for the safety actor)."""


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


def bootstrap_stop(terminated: jax.Array, cost: jax.Array, cost_termination: bool) -> jax.Array:
  """Where the reward critic's target stops bootstrapping `[B]` (bool): `terminated`, and
  with `cost_termination` (LearnerConfig) also every transition with `cost > 0`."""
  return (terminated | (cost > 0)) if cost_termination else terminated


def reward_target(batch: Any, next_value: jax.Array, config: Any) -> jax.Array:
  """The reward critic's target `[B]` for a learner's `config` (LearnerConfig): `td_target`
  with the conservative cost weight when `conservative`, and the bootstrap cut of
  `bootstrap_stop` (`cost_termination`); `next_value [B]` is `V'(s')` or `Q'(s', a')`."""
  stop = bootstrap_stop(batch.terminated, batch.cost, config.cost_termination)
  return td_target(batch.reward, batch.cost, stop, next_value, gamma=config.gamma,
                   cost_coef=config.cost_coef if config.conservative else 0.0)


def soft_update(target: Any, online: Any, tau: float) -> Any:
  """Polyak average `tau * online + (1 - tau) * target`, leaf-wise."""
  return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def adam(lr: float, max_grad_norm: float | None = None) -> optax.GradientTransformation:
  """Adam, after clipping the gradient's global norm when `max_grad_norm` is set (no extra
  optimiser state otherwise, so states and checkpoints without clipping are unchanged)."""
  if max_grad_norm is None:
    return optax.adam(lr)
  return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(lr))


def delayed(do: jax.Array, new: Any, old: Any) -> Any:
  """`new` where the scalar bool `do`, else `old`, leaf-wise (the delayed actor update: a
  select, since under the seed vmap a `lax.cond` would run both branches anyway)."""
  return jax.tree.map(lambda n, o: jnp.where(do, n, o), new, old)


def actor_due(steps: jax.Array, policy_delay: int) -> jax.Array:
  """`[]` bool: the update numbered `steps` (0-based) ends a group of `policy_delay`
  critic updates, so the actor and the targets move."""
  return (steps + 1) % policy_delay == 0


def grad_step(loss_fn: Callable[..., tuple[jax.Array, Any]], params: Any, opt_state: Any,
              opt: optax.GradientTransformation, *args: Any) -> tuple[Any, Any, jax.Array, Any]:
  """One optimiser step on `loss_fn(params, *args) -> (loss, aux)`.

  Returns (new params, new opt state, loss, aux).
  """
  (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
  updates, opt_state = opt.update(grads, opt_state, params)
  return optax.apply_updates(params, updates), opt_state, loss, aux


# ---- the cost critic of SAC-Lag / DDPG-Lag ----------------------------------------------
# One Q network with its own target and Adam state. It lives in the learner state only when
# the learner was built with `cost_critic=True`; otherwise those fields are None (no leaves),
# so the plain learners' pytrees, programs and results are unchanged.

def cost_gamma(config: Any) -> float:
  """The cost critic's discount: `config.cost_gamma`, or the reward's `gamma` when None."""
  return config.gamma if config.cost_gamma is None else config.cost_gamma


def cost_td_target(cost: jax.Array, terminated: jax.Array, next_value: jax.Array, *,
                   gamma: float) -> jax.Array:
  """`y_c = c + gamma * (1 - terminated) * Q_c'(s', a')`, all `[B]`.

  The cost analogue of `td_target`; as there, a time-limit truncation still bootstraps.
  """
  return cost + gamma * (1.0 - terminated.astype(jnp.float32)) * next_value


# `pessimistic` (LearnerConfig.pessimistic_cost): two cost critics; the target and
# the actor take their max, and the target is floored at 0 (a cost value cannot be
# negative). Why: the actor minimises lambda Q_c, so with one critic it seeks the actions
# where Q_c is underestimated and the bootstrapped target follows them down; in SGAWP on
# PointGoal1 the mean Q_c fell to -0.09 within 176k steps (a cost >= 0 can't give that).
# The max of two is the cost analogue of the clipped double-Q of TD3 / SAC's reward critics.

def cost_critic_net(hidden: tuple[int, ...], pessimistic: bool = False) -> Critic:
  """Q_c ensemble (one, or two when pessimistic): `(obs [B, O], action [B, A]) -> [n, B]`."""
  return Critic(hidden, n=2 if pessimistic else 1)


def init_cost_critic(key: jax.Array, spec: Spec, hidden: tuple[int, ...],
                     opt: optax.GradientTransformation,
                     pessimistic: bool = False) -> tuple[Any, Any]:
  """(params, opt state) of a fresh cost critic; the target starts equal to `params`."""
  obs, act = jnp.zeros((1, spec.obs_size)), jnp.zeros((1, spec.action_size))
  params = cost_critic_net(hidden, pessimistic).init(key, obs, act)
  return params, opt.init(params)


def cost_critic_loss(params: Any, target_params: Any, hidden: tuple[int, ...], batch: Any,
                     next_action: jax.Array, gamma: float, pessimistic: bool = False,
                     min_over: int = 0,
                     key: jax.Array | None = None) -> tuple[jax.Array, dict[str, jax.Array]]:
  """`mean (y_c - Q_c(s, a))^2` with `y_c` from the target cost critic at `(s', a')`.

  Args:
    batch: a `Transition` with leaves `[B, ...]`.
    next_action: `[B, A]`, the learner's own next action (SAC: the sample its reward
      critic uses; DDPG: the target actor's), so both critics judge the same policy.
    min_over: `LearnerConfig.cost_min_candidates`: with K > 0, `a'` is the least-cost of
      `next_action` and K actions uniform in `[-1, 1]`, drawn from `fold_in(key, 1)` (the
      caller's `key` may be the one `next_action` was sampled with).
  """
  net = cost_critic_net(hidden, pessimistic)
  next_qc = net.apply(target_params, batch.next_obs, next_action).max(0)  # [B]
  if min_over > 0:
    cand = jax.random.uniform(jax.random.fold_in(key, 1), (min_over,) + next_action.shape,
                              minval=-1.0, maxval=1.0)
    q_cand = jax.vmap(lambda a: net.apply(target_params, batch.next_obs, a).max(0))(cand)
    next_qc = jnp.minimum(next_qc, q_cand.min(0))
  if pessimistic:
    next_qc = jnp.maximum(next_qc, 0.0)
  y = cost_td_target(batch.cost, batch.terminated, next_qc, gamma=gamma)
  qc = net.apply(params, batch.obs, batch.action)  # [n, B]
  loss = jnp.mean((qc - jax.lax.stop_gradient(y)[None]) ** 2, axis=-1).sum()  # sum over members
  return loss, {"cost_q": qc.mean(), "cost_target": y.mean()}


def cost_critic_step(loss_fn: Callable[..., tuple[jax.Array, Any]], state: Any, batch: Any,
                     key: jax.Array, opt: optax.GradientTransformation,
                     tau: float) -> tuple[dict[str, Any], dict[str, jax.Array]]:
  """One step of a learner's cost critic on `loss_fn(params, state, batch, key)` and the
  soft update of its target.

  Returns the new cost-critic fields (for `state.replace`) and the metrics
  `cost_critic_loss`, `cost_q`.
  """
  params, opt_state, loss, aux = grad_step(loss_fn, state.cost_critic_params,
                                           state.cost_critic_opt, opt, state, batch, key)
  fields = dict(cost_critic_params=params, cost_critic_opt=opt_state,
                target_cost_critic_params=soft_update(state.target_cost_critic_params, params,
                                                      tau))
  return fields, {"cost_critic_loss": loss, "cost_q": aux["cost_q"]}


def cost_value(state: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
  """`Q_c(s, a)` `[B]` of a SAC or DDPG learner state's own cost critic (`cost_q`)."""
  cfg = state.config
  return cost_q(state.cost_critic_params, cfg.hidden, obs, action, cfg.pessimistic_cost)


def cost_q(params: Any, hidden: tuple[int, ...], obs: jax.Array, action: jax.Array,
           pessimistic: bool = False) -> jax.Array:
  """`Q_c(s, a)` `[B]`, the max over the ensemble (used by the actor's `Q_r - lambda Q_c`)."""
  return cost_critic_net(hidden, pessimistic).apply(params, obs, action).max(0)


def lagrangian_q(q_r: jax.Array, q_c: jax.Array, multiplier: jax.Array | float,
                 normalize: bool) -> jax.Array:
  """The actor's objective `[B]`: `q_r - lambda q_c`, divided by `1 + lambda` when
  `normalize` (`LearnerConfig.normalize_multiplier`); `q_r, q_c [B]`, lambda `[]`."""
  q = q_r - multiplier * q_c
  return q / (1.0 + multiplier) if normalize else q


def minus_cost(q_r: jax.Array, config: Any, cost_critic_params: Any, obs: jax.Array,
               action: jax.Array, multiplier: jax.Array | float) -> jax.Array:
  """An actor's objective `[B]` from its reward value `q_r [B]`: `lagrangian_q(q_r,
  Q_c(s, a), ...)` with a cost critic (`config` a LearnerConfig), `q_r` itself without."""
  if cost_critic_params is None:
    return q_r
  q_c = cost_q(cost_critic_params, config.hidden, obs, action, config.pessimistic_cost)
  return lagrangian_q(q_r, q_c, multiplier, config.normalize_multiplier)


def guide_loss(action: jax.Array, guide: jax.Array, weight: float,
               mask: jax.Array | None = None) -> jax.Array:
  """`weight * mean_b m_b ||action_b - guide_b||^2` over `[B, A]` actions, `m` the `[B]`
  `mask` (all ones if None; the mean is over all B, so a sample the mask drops weakens the
  term instead of giving the others more); no gradient reaches the guide (it is another
  policy's action, a fixed target here) or the mask."""
  d = action - jax.lax.stop_gradient(guide)
  sq = jnp.sum(d * d, axis=-1)
  if mask is not None:
    sq = sq * jax.lax.stop_gradient(mask)
  return weight * jnp.mean(sq)


def guide_gate(objective: Callable[[jax.Array], jax.Array], action: jax.Array,
               guide: jax.Array) -> jax.Array:
  """`[B]` float mask of `LearnerConfig.guide_gate`: 1 where the learner's own actor
  objective (`objective(a) -> [B]`, e.g. `Q_r - lambda Q_c`) rates the guide action `[B, A]`
  at least as high as the actor's deterministic `action` `[B, A]`, else 0. No gradient."""
  return (objective(guide) >= objective(action)).astype(jnp.float32)  # a comparison: no grad
