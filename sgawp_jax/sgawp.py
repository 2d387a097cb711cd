"""One vectorised SGAWP iteration (Algorithm 1) for S seeds at once.

Per iteration and seed: the task policy steps its N envs and the safety policy its own N
envs; task transitions always enter the shared buffer, safety transitions only where
`r_t >= threshold` (Algorithm 2, line 9); the episode-minimum tracker and the three-point
threshold advance; then `updates_per_iter` times: sample a batch per learner, add the
scaled curiosity reward, update the ICM, the task learner and the safety learner.

Layout of the carry: per-seed learning state `AgentState` has leaves `[S, ...]`; the
env state is `[S, 2N, ...]`, task envs first, safety envs last. Both policies' envs step
in *one* call on the flattened `[S * 2N]` batch, outside the seed vmap: the vectorised
MJX step at these sizes is latency-bound (one call for 16 or 96 envs costs about the
same), so one call instead of 2S calls is most of the speed; and under vmap the
auto-reset `lax.cond` would become a select that pays for a reset on every step.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from envs.types import State
from envs.wrappers import wrap_for_training
from sgawp_jax import buffer as buf
from sgawp_jax import curiosity as icm
from sgawp_jax import learners
from sgawp_jax import threshold as thr
from sgawp_jax.config import SGAWPConfig


@struct.dataclass
class EpisodeStats:
  """Sums since the last chunk start (per seed, `[]` each)."""

  task_return: jax.Array
  task_cost: jax.Array
  task_episodes: jax.Array
  safety_return: jax.Array
  safety_cost: jax.Array
  safety_episodes: jax.Array
  safety_kept: jax.Array  # safety transitions that passed the filter
  safety_offered: jax.Array

  @classmethod
  def zeros(cls) -> "EpisodeStats":
    z = jnp.zeros((), jnp.float32)
    return cls(z, z, z, z, z, z, z, z)


@struct.dataclass
class AgentState:
  """Learning state of one seed (vmapped: leaves gain a leading `[S]`)."""

  task: Any  # SACState | DDPGState
  safety: Any
  curiosity: icm.CuriosityState
  buffer: buf.BufferState
  threshold: thr.ThresholdState
  stats: EpisodeStats
  key: jax.Array  # [2] uint32
  iteration: jax.Array  # [] int32
  total_cost: jax.Array  # [] float32 training cost over all env steps (for the cost rate)


@struct.dataclass
class Carry:
  """The whole training state: `agent` leaves `[S, ...]`, `env` leaves `[S, 2N, ...]`
  (envs `[:N]` belong to the task policy, `[N:]` to the safety policy)."""

  agent: AgentState
  env: State


def _flat(tree: Any) -> Any:
  return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), tree)


def _unflat(tree: Any, s: int) -> Any:
  # Explicit sizes, not -1: some leaves are zero-sized (absent object groups).
  return jax.tree.map(lambda x: x.reshape((s, x.shape[0] // s) + x.shape[1:]), tree)


@struct.dataclass
class EvalCarry:
  """Scan carry of `SGAWP.evaluate`: env state `[S, M, ...]`, the rest `[S, M]`."""

  env: State
  alive: jax.Array  # bool: the episode has not ended yet (later steps are not counted)
  ret: jax.Array
  cost: jax.Array
  length: jax.Array


class SGAWP:
  """Static pieces (env, config, learner modules) and the pure functions over a `Carry`."""

  def __init__(self, env: Any, config: SGAWPConfig):
    config.validate()
    self.config = config
    self.raw_env = env
    self.env = wrap_for_training(env, config.episode_length)
    self.episode_length = config.episode_length or env.episode_length
    self.spec = learners.Spec(env.observation_size, env.action_size)
    self.task_learner = learners.get(config.task.algo)
    self.safety_learner = learners.get(config.safety.algo)

  # ---- init ---------------------------------------------------------------------------
  def _init_agent(self, key: jax.Array) -> AgentState:
    cfg = self.config
    kt, ks, kc, key = jax.random.split(key, 4)
    return AgentState(
        task=self.task_learner.init(kt, self.spec, cfg.task),
        safety=self.safety_learner.init(ks, self.spec, cfg.safety),
        curiosity=icm.init(kc, self.spec, cfg.curiosity),
        buffer=buf.init(cfg.buffer.capacity, self.spec.obs_size, self.spec.action_size,
                        cfg.buffer.obs_dtype),
        threshold=thr.init(cfg.num_envs, cfg.threshold.k_episodes), stats=EpisodeStats.zeros(),
        key=key, iteration=jnp.zeros((), jnp.int32), total_cost=jnp.zeros((), jnp.float32))

  def init(self, seeds: Sequence[int]) -> Carry:
    """Carry for runs with the given integer seeds (run i depends only on `seeds[i]`)."""
    keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
    k_agent, k_env = jnp.moveaxis(jax.vmap(lambda k: jax.random.split(k, 2))(keys), 1, 0)
    env_keys = _flat(jax.vmap(lambda k: jax.random.split(k, 2 * self.config.num_envs))(k_env))
    return Carry(agent=jax.vmap(self._init_agent)(k_agent),
                 env=_unflat(self.env.reset(env_keys), len(seeds)))

  # ---- acting -------------------------------------------------------------------------
  def _act(self, module: Any, lstate: Any, obs: jax.Array, key: jax.Array, *, random: bool,
           deterministic: bool = False) -> jax.Array:
    """Actions `[N, A]` of one seed's policy (uniform in [-1, 1] during warm-up)."""
    if random:
      return jax.random.uniform(key, obs.shape[:1] + (self.spec.action_size,), minval=-1.0,
                                maxval=1.0)
    return module.act(lstate, obs, key, deterministic)

  def _step_envs(self, env_state: State, action: jax.Array) -> State:
    s = action.shape[0]
    return _unflat(self.env.step(_flat(env_state), _flat(action)), s)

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

    def one(a: AgentState, k: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
      k_bt, k_bs, k_ut, k_us = jax.random.split(k, 4)
      bt = buf.sample(a.buffer, k_bt, cfg.task.batch_size)
      bs = buf.sample(a.buffer, k_bs, cfg.safety.batch_size)
      # Intrinsic reward from the ICM before its own update, for both learners.
      r_int_t = icm.intrinsic_reward(a.curiosity, bt)
      r_int_s = icm.intrinsic_reward(a.curiosity, bs)
      cur, m_icm = icm.update(a.curiosity, bt)
      task, m_t = self.task_learner.update(a.task, bt.replace(reward=bt.reward + r_int_t), k_ut)
      safety, m_s = self.safety_learner.update(a.safety, bs.replace(reward=bs.reward + r_int_s),
                                               k_us)
      m = {**{f"task/{k}": v for k, v in m_t.items()},
           **{f"safety/{k}": v for k, v in m_s.items()}, **m_icm,
           "intrinsic_reward": r_int_t.mean()}
      return a.replace(task=task, safety=safety, curiosity=cur), m

    agent, ms = jax.lax.scan(one, agent, jax.random.split(key, cfg.updates_per_iter))
    return agent, jax.tree.map(jnp.mean, ms)

  def _store(self, agent: AgentState, task_tr: buf.Transition, safe_tr: buf.Transition,
             safe_done: jax.Array) -> tuple[AgentState, jax.Array]:
    """Filters the safety transitions, stores both sets, advances the threshold (one seed).

    Returns the new state and how many safety transitions passed the filter.
    """
    keep_safe = (thr.keep_mask(agent.threshold, safe_tr.reward) if self.config.threshold.enabled
                 else jnp.ones_like(safe_done))
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), task_tr, safe_tr)
    keep = jnp.concatenate([jnp.ones_like(keep_safe), keep_safe])
    return agent.replace(
        buffer=buf.add(agent.buffer, both, keep),
        threshold=thr.observe(agent.threshold, safe_tr.reward, safe_done),
        total_cost=agent.total_cost + task_tr.cost.sum() + safe_tr.cost.sum()
    ), keep_safe.sum(dtype=jnp.float32)

  def iteration(self, carry: Carry, *, random: bool = False,
                learn: bool = True) -> tuple[Carry, dict[str, jax.Array]]:
    """One Algorithm-1 iteration for all seeds; metrics are `[S]` scalars each.

    `random=True` acts uniformly (warm-up); `learn=False` skips the gradient updates.
    """
    agent = carry.agent
    keys = jax.vmap(lambda k: jax.random.split(k, 4))(agent.key)  # [S, 4, 2]
    act = lambda m, ls, o, k: jax.vmap(lambda l, oo, kk: self._act(m, l, oo, kk, random=random))(
        ls, o, k)
    # Task policy then safety policy act on their own envs (Algorithm 1, lines 4 and 7).
    n = self.config.num_envs
    part = lambda tree, sl: jax.tree.map(lambda x: x[:, sl], tree)
    task_env, safety_env = part(carry.env, slice(0, n)), part(carry.env, slice(n, 2 * n))
    a_task = act(self.task_learner, agent.task, task_env.obs, keys[:, 1])
    a_safe = act(self.safety_learner, agent.safety, safety_env.obs, keys[:, 2])
    nstate = self._step_envs(carry.env, jnp.concatenate([a_task, a_safe], axis=1))
    n_task, n_safe = part(nstate, slice(0, n)), part(nstate, slice(n, 2 * n))
    task_tr = self._transition(task_env, n_task, a_task, buf.TASK_POLICY)
    safe_tr = self._transition(safety_env, n_safe, a_safe, buf.SAFETY_POLICY)
    agent, kept = jax.vmap(self._store)(agent, task_tr, safe_tr, n_safe.done)

    # Episode stats from the auto-reset summaries (valid where done).
    st = agent.stats
    f32 = lambda x: x.astype(jnp.float32).sum(-1)
    st = st.replace(
        task_return=st.task_return + n_task.info["final_return"].sum(-1),
        task_cost=st.task_cost + n_task.info["final_cost"].sum(-1),
        task_episodes=st.task_episodes + f32(n_task.done),
        safety_return=st.safety_return + n_safe.info["final_return"].sum(-1),
        safety_cost=st.safety_cost + n_safe.info["final_cost"].sum(-1),
        safety_episodes=st.safety_episodes + f32(n_safe.done),
        safety_kept=st.safety_kept + kept,
        safety_offered=st.safety_offered + float(self.config.num_envs))
    agent = agent.replace(stats=st, key=keys[:, 0], iteration=agent.iteration + 1)
    metrics: dict[str, jax.Array] = {}
    if learn:
      agent, metrics = jax.vmap(self._learn)(agent, keys[:, 3])
    return Carry(agent=agent, env=nstate), metrics

  # ---- evaluation ---------------------------------------------------------------------
  def evaluate(self, carry: Carry, keys: jax.Array) -> dict[str, jax.Array]:
    """Deterministic safety (target) policy over M = `eval_episodes` fresh episodes per seed.

    Args:
      keys: `[S, 2]` eval keys (not taken from the training RNG, so eval does not change
        the training trajectory).
    Returns:
      `[S]` each: `eval_reward` (mean ER), `eval_cost` (mean ESC), `eval_cost_rate`
      (cost per step), `eval_length`.
    """
    m = self.config.eval_episodes
    s = keys.shape[0]
    env_keys = _flat(jax.vmap(lambda k: jax.random.split(k, m))(keys))
    state = _unflat(self.env.reset(env_keys), s)
    zeros = jnp.zeros((s, m), jnp.float32)
    safety = carry.agent.safety

    def body(c: EvalCarry, _) -> tuple[EvalCarry, None]:
      a = jax.vmap(lambda l, o: self.safety_learner.act(l, o, None, True))(safety, c.env.obs)
      n = self._step_envs(c.env, a)
      alive_f = c.alive.astype(jnp.float32)
      return EvalCarry(env=n, alive=c.alive & ~n.done, ret=c.ret + alive_f * n.reward,
                       cost=c.cost + alive_f * n.cost, length=c.length + alive_f), None

    init = EvalCarry(env=state, alive=jnp.ones((s, m), bool), ret=zeros, cost=zeros,
                     length=zeros)
    out, _ = jax.lax.scan(body, init, None, length=self.episode_length)
    return {"eval_reward": out.ret.mean(-1), "eval_cost": out.cost.mean(-1),
            "eval_cost_rate": out.cost.sum(-1) / jnp.maximum(out.length.sum(-1), 1.0),
            "eval_length": out.length.mean(-1)}
