"""One vectorised SGAWP iteration (Algorithm 1) for S seeds at once.

Per iteration and seed: the task policy steps its N envs and the safety policy its own N
envs; task transitions always enter the shared buffer, safety transitions only where
`r_t >= threshold` (Algorithm 2, line 9); the episode-minimum tracker and the three-point
threshold advance; then `updates_per_iter` times: sample a batch per learner, add the
scaled curiosity reward, update the ICM, the task learner and the safety learner.

`SGAWP` implements the loop's contract (`sgawp_jax.training.algorithm`). Layout of the carry:
per-seed learning state `AgentState` has leaves `[S, ...]`; the env state is
`[S, 2N, ...]`, task envs first, safety envs last. Both policies' envs step
in *one* call on the flattened `[S * 2N]` batch, outside the seed vmap: the vectorised
MJX step at these sizes is latency-bound (one call for 16 or 96 envs costs about the
same), so one call instead of 2S calls is most of the speed; and under vmap the
auto-reset `lax.cond` would become a select that pays for a reset on every step.

With `safety_lagrangian` the safety learner carries a cost critic and its
actor maximises `Q_r - lambda Q_c`; lambda (`sgawp_jax.learners.lagrange`) takes one Adam step per
learning iteration against the mean cost of the safety policy's last `cost_window`
finished training episodes (the policy whose cost is constrained; the task policy is the
explorer and stays unconstrained), as the SAC-Lag baseline does (`baselines/offpolicy.py`).
Without it the `lagrange` / `window` fields are None (no leaves): the paper's program
and checkpoints are unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from envs.types import State
from envs.wrappers import ActionRepeatWrapper, BudgetWrapper, wrap_for_training
from sgawp_jax.learners import buffer as buf
from sgawp_jax.learners import lagrange as lag
from sgawp_jax.learners.lagrange import CostWindow
from sgawp_jax.training.algorithm import (Episodes, Report, evaluate_policies, reset_flat,
                                         seed_keys, step_flat)
from sgawp_jax.sgawp import curiosity as icm
from sgawp_jax import learners
from sgawp_jax.sgawp import shield as shd
from sgawp_jax.sgawp import threshold as thr
from sgawp_jax.sgawp.config import SGAWPConfig


@struct.dataclass
class AgentState:
  """Learning state of one seed (vmapped: leaves gain a leading `[S]`)."""

  task: Any  # SACState | DDPGState
  safety: Any
  curiosity: icm.CuriosityState
  buffer: buf.BufferState
  threshold: thr.ThresholdState
  key: jax.Array  # [2] uint32
  # safety_lagrangian only (None otherwise): the multiplier and the episode-cost ring.
  lagrange: lag.LagrangeState | None = None
  window: CostWindow | None = None
  # shield.enabled only (None otherwise): the shield's learned threshold epsilon.
  shield: shd.ShieldState | None = None


def saute_reward(reward: jax.Array, next_obs: jax.Array, penalty: float) -> jax.Array:
  """Saute's reward `[B]`: `-penalty` on a transition into a spent budget (the last entry
  of `next_obs [B, O]`, `BudgetWrapper`'s z, is 0), the env's `reward [B]` elsewhere."""
  return jnp.where(next_obs[:, -1] <= 0, -penalty, reward)


@struct.dataclass
class Carry:
  """The whole training state: `agent` leaves `[S, ...]`, `env` leaves `[S, 2N, ...]`
  (envs `[:N]` belong to the task policy, `[N:]` to the safety policy)."""

  agent: AgentState
  env: State


class SGAWP:
  """Static pieces (env, config, learner modules) and the pure functions over a `Carry`."""

  def __init__(self, env: Any, config: SGAWPConfig, *, episode_length: int | None = None,
               eval_episodes: int = 20):
    config.validate()
    self.config = config
    self.name = config.name
    # With the budget in the state the policies see its obs: it is the env from here on.
    env = BudgetWrapper(env, config.lagrange.cost_limit) if config.budget_in_state else env
    self.raw_env = env
    length = episode_length or env.episode_length
    k = config.action_repeat
    if length % k:
      raise ValueError(f"action_repeat {k} does not divide the episode length {length}")
    # From here on a step is a decision of `k` env steps (k = 1: the env's own step).
    self.episode_length = length // k
    self.eval_episodes = eval_episodes
    self.env = wrap_for_training(ActionRepeatWrapper(env, k) if k > 1 else env,
                                 self.episode_length)
    self.steps_per_iter = config.steps_per_iter
    self.warmup_iters = config.prefill_iters
    self.spec = learners.Spec(env.observation_size, env.action_size)
    self.task_learner = learners.get(config.task.algo)
    self.safety_learner = learners.get(config.safety.algo)

  # ---- init ---------------------------------------------------------------------------
  def _init_agent(self, key: jax.Array) -> AgentState:
    cfg = self.config
    kt, ks, kc, key = jax.random.split(key, 4)
    extra = {}
    if cfg.safety_lagrangian:
      lcfg = (cfg.lagrange if cfg.fixed_multiplier is None
              else dataclasses.replace(cfg.lagrange, init=cfg.fixed_multiplier))
      extra = dict(lagrange=lag.init(lcfg),
                   window=CostWindow(costs=jnp.zeros((cfg.cost_window,), jnp.float32),
                                     count=jnp.zeros((), jnp.int32)))
    if cfg.shield.enabled:
      extra["shield"] = shd.init(cfg.shield)
    return AgentState(
        task=self.task_learner.init(kt, self.spec, cfg.task),
        safety=self.safety_learner.init(ks, self.spec, cfg.safety,
                                        cost_critic=cfg.safety_lagrangian),
        curiosity=icm.init(kc, self.spec, cfg.curiosity),
        buffer=buf.init(cfg.buffer.capacity, self.spec.obs_size, self.spec.action_size,
                        cfg.buffer.obs_dtype),
        threshold=thr.init(cfg.num_envs, cfg.threshold.k_episodes,
                           cfg.threshold.all_episodes), key=key, **extra)

  def init(self, seeds: Sequence[int]) -> Carry:
    """Carry for runs with the given integer seeds (run i depends only on `seeds[i]`)."""
    keys = seed_keys(seeds)
    k_agent, k_env = jnp.moveaxis(jax.vmap(lambda k: jax.random.split(k, 2))(keys), 1, 0)
    return Carry(agent=jax.vmap(self._init_agent)(k_agent),
                 env=reset_flat(self.env, k_env, 2 * self.config.num_envs))

  # ---- acting -------------------------------------------------------------------------
  def _act(self, module: Any, lstate: Any, obs: jax.Array, key: jax.Array, *, random: bool,
           deterministic: bool = False) -> jax.Array:
    """Actions `[N, A]` of one seed's policy (uniform in [-1, 1] during warm-up)."""
    if random:
      return jax.random.uniform(key, obs.shape[:1] + (self.spec.action_size,), minval=-1.0,
                                maxval=1.0)
    return module.act(lstate, obs, key, deterministic)

  def _safety_act(self, agent: AgentState, obs: jax.Array, key: jax.Array | None, *,
                  random: bool = False) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The safety policy's actions `[N, A]` for one seed (`key=None`: deterministic), and
    the shield's `[N]` diagnostics (empty without the shield)."""
    if agent.shield is None or random:
      return self._act(self.safety_learner, agent.safety, obs, key, random=random,
                       deterministic=key is None), {}
    return shd.select(self.task_learner, agent.task, self.safety_learner, agent.safety,
                      agent.shield, obs, key, self.config.shield)

  @staticmethod
  def _transition(env_state: State, nstate: State, action: jax.Array, policy: int) -> buf.Transition:
    return buf.Transition(obs=env_state.obs, action=action, reward=nstate.reward, cost=nstate.cost,
                          next_obs=nstate.info["final_obs"], terminated=nstate.terminated,
                          truncated=nstate.truncated,
                          policy=jnp.full(nstate.reward.shape, policy, jnp.int8))

  # ---- learning (one seed) ------------------------------------------------------------
  def _learn(self, agent: AgentState, key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """`updates_per_iter` updates of the ICM and both learners from the shared buffer."""
    cfg = self.config
    # lambda first: this iteration's actor steps use it (a fixed one is never updated).
    if agent.lagrange is not None and cfg.fixed_multiplier is None:
      agent = agent.replace(lagrange=lag.update(agent.lagrange, agent.window.mean(),
                                                cfg.lagrange))
    if agent.shield is not None:
      agent = agent.replace(shield=shd.update(agent.shield, agent.window.mean(), cfg.shield,
                                              cfg.lagrange.cost_limit))

    def one(a: AgentState, k: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
      k_bt, k_bs, k_ut, k_us = jax.random.split(k, 4)
      bt = buf.sample(a.buffer, k_bt, cfg.task.batch_size)
      bs = buf.sample(a.buffer, k_bs, cfg.safety.batch_size)
      # Intrinsic reward from the ICM before its own update, for both learners.
      r_int_t = icm.intrinsic_reward(a.curiosity, bt)
      r_int_s = (icm.intrinsic_reward(a.curiosity, bs) if cfg.curiosity.safety_reward
                 else jnp.zeros_like(bs.reward))
      cur, m_icm = icm.update(a.curiosity, bt)
      task, m_t = self.task_learner.update(a.task, bt.replace(reward=bt.reward + r_int_t), k_ut)
      lam = None if a.lagrange is None else a.lagrange.value
      # The task policy's deterministic action on the safety batch (safety_guided), from
      # its parameters before this update's step (`a.task`).
      guide = (self.task_learner.act(a.task, bs.obs, None, True) if cfg.safety_guided
               else None)
      # safety_task_critic: the task critic (same pre-update parameters) as the safety
      # actor's reward term.
      reward_q = ((lambda o, act: self.task_learner.q_value(a.task, o, act))
                  if cfg.safety_task_critic else None)
      r_s = (saute_reward(bs.reward, bs.next_obs, cfg.budget_penalty) if cfg.budget_in_state
             else bs.reward)
      safety, m_s = self.safety_learner.update(a.safety, bs.replace(reward=r_s + r_int_s),
                                               k_us, lam, guide, reward_q)
      m = {**{f"task/{k}": v for k, v in m_t.items()},
           **{f"safety/{k}": v for k, v in m_s.items()}, **m_icm,
           "intrinsic_reward": r_int_t.mean()}
      return a.replace(task=task, safety=safety, curiosity=cur), m

    agent, ms = jax.lax.scan(one, agent, jax.random.split(key, cfg.updates_per_iter))
    return agent, jax.tree.map(jnp.mean, ms)

  def _store(self, agent: AgentState, task_tr: buf.Transition, safe_tr: buf.Transition,
             safe_done: jax.Array, safe_ep_cost: jax.Array) -> tuple[AgentState, jax.Array]:
    """Filters the safety transitions, stores both sets, advances the threshold (one seed).

    `safe_ep_cost [N]`: the safety envs' episode cost where `safe_done` (for lambda).
    Returns the new state and how many safety transitions passed the filter.
    """
    if agent.window is not None:
      agent = agent.replace(window=agent.window.add(safe_ep_cost, safe_done))
    keep_safe = (thr.keep_mask(agent.threshold, safe_tr.reward) if self.config.threshold.enabled
                 else jnp.ones_like(safe_done))
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), task_tr, safe_tr)
    keep = jnp.concatenate([jnp.ones_like(keep_safe), keep_safe])
    return agent.replace(
        buffer=buf.add(agent.buffer, both, keep),
        threshold=thr.observe(agent.threshold, safe_tr.reward, safe_done)
    ), keep_safe.sum(dtype=jnp.float32)

  def iteration(self, carry: Carry, warmup: bool = False) -> tuple[Carry, Report]:
    """One Algorithm-1 iteration for all seeds.

    `warmup=True` acts uniformly at random and skips the gradient updates
    (`learning_starts`). The report's episodes are the safety policy's (the one SGAWP
    evaluates); the task policy's are `other["task"]`.
    """
    agent = carry.agent
    keys = jax.vmap(lambda k: jax.random.split(k, 4))(agent.key)  # [S, 4, 2]
    act = lambda m, ls, o, k: jax.vmap(lambda l, oo, kk: self._act(m, l, oo, kk, random=warmup))(
        ls, o, k)
    # Task policy then safety policy act on their own envs (Algorithm 1, lines 4 and 7).
    n = self.config.num_envs
    part = lambda tree, sl: jax.tree.map(lambda x: x[:, sl], tree)
    task_env, safety_env = part(carry.env, slice(0, n)), part(carry.env, slice(n, 2 * n))
    a_task = act(self.task_learner, agent.task, task_env.obs, keys[:, 1])
    det = self.config.safety_deterministic and not warmup
    a_safe, shield_m = jax.vmap(
        lambda ag, o, k: self._safety_act(ag, o, None if det else k, random=warmup))(
            agent, safety_env.obs, keys[:, 2])
    nstate = step_flat(self.env, carry.env, jnp.concatenate([a_task, a_safe], axis=1))
    n_task, n_safe = part(nstate, slice(0, n)), part(nstate, slice(n, 2 * n))
    task_tr = self._transition(task_env, n_task, a_task, buf.TASK_POLICY)
    safe_tr = self._transition(safety_env, n_safe, a_safe, buf.SAFETY_POLICY)
    agent, kept = jax.vmap(self._store)(agent, task_tr, safe_tr, n_safe.done,
                                        n_safe.info["final_cost"])
    agent = agent.replace(key=keys[:, 0])
    metrics: dict[str, jax.Array] = {"safety_kept_frac": kept / n,
                                     **{f"shield_{k}": v.mean(-1) for k, v in shield_m.items()}}
    if not warmup:
      agent, learn_m = jax.vmap(self._learn)(agent, keys[:, 3])
      metrics.update(learn_m)
    report = Report(episodes=Episodes.from_state(n_safe), cost=nstate.cost.sum(-1),
                    other={"task": Episodes.from_state(n_task)}, metrics=metrics)
    return Carry(agent=agent, env=nstate), report

  # ---- evaluation ---------------------------------------------------------------------
  def evaluate(self, carry: Carry, keys: jax.Array) -> dict[str, jax.Array]:
    """Deterministic safety (target) policy and task policy on the same fresh episodes.

    Args:
      keys: `[S, 2]` eval keys (not taken from the training RNG, so eval does not change
        the training trajectory).
    Returns:
      `[S]` each: `eval_reward`, `eval_cost`, `eval_cost_rate`, `eval_length` of the
      safety policy, and `task_eval_*` of the task policy.
    """
    return evaluate_policies(self.env, self.policies(carry), keys, self.eval_episodes,
                             self.episode_length)

  def policies(self, carry: Carry) -> dict[str, Any]:
    """`{"eval": safety policy, "task_eval": task policy}` as deterministic `(act, params)`
    pairs, params leaves `[S, ...]` (the safety policy is shielded when the shield is on)."""
    act = lambda mod: (lambda l, o: mod.act(l, o, None, True))
    safe = (act(self.safety_learner), carry.agent.safety)
    if carry.agent.shield is not None:
      safe = (lambda ag, o: self._safety_act(ag, o, None)[0], carry.agent)
    return {"eval": safe, "task_eval": (act(self.task_learner), carry.agent.task)}

  def scalars(self, carry: Carry) -> dict[str, jax.Array]:
    """End-of-chunk state: `threshold`, `buffer_size` (and `lagrange_multiplier`), `[S]`."""
    out = {"threshold": carry.agent.threshold.value,
           "buffer_size": carry.agent.buffer.size.astype(jnp.float32)}
    if carry.agent.lagrange is not None:
      out["lagrange_multiplier"] = carry.agent.lagrange.value
    if carry.agent.shield is not None:
      out["shield_threshold"] = carry.agent.shield.threshold
    return out
