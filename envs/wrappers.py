"""Training wrappers: episode bookkeeping, vmap, and auto-reset that keeps the final obs.

Apply them in this order (what `wrap_for_training` does):
`AutoReset(Vmap(Episode(env)))`. Episode counts steps per env and truncates at the
episode length; Vmap batches `[N]`; AutoReset resets finished envs with a fresh
random layout and keeps what the caller needs from the finished episode in `info`:

- `info["final_obs"]`: `[N, obs_dim]` the observation the step produced (the terminal
  observation where `done`, equal to `obs` elsewhere), for bootstrapping truncations.
- `info["final_return"]`, `info["final_cost"]`, `info["final_length"]`: `[N]` sums of
  the finished episode, valid where `done` (0 elsewhere).
"""

from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp

from envs import chunked
from envs.types import State


class Wrapper:
  """Forwards every attribute to the wrapped env."""

  def __init__(self, env: Any):
    self.env = env

  def __getattr__(self, name: str) -> Any:
    if name == "step_batch":  # a batched step must be implemented by each wrapper
      raise AttributeError(name)
    return getattr(self.env, name)

  @property
  def unwrapped(self) -> Any:
    return getattr(self.env, "unwrapped", self.env)


class ElementwiseWrapper(Wrapper, abc.ABC):
  """A wrapper whose step is `_step(inner_step, state, action)`, one elementwise rule
  for the wrapped env's `step` and, where it has one, its batched `step_batch` alike."""

  @abc.abstractmethod
  def _step(self, step: Any, state: State, action: jax.Array) -> State:
    """The next state from `step(state, action)`, `step` the wrapped env's (batched) step."""

  def step(self, state: State, action: jax.Array) -> State:
    return self._step(self.env.step, state, action)

  @property
  def step_batch(self):
    """Batched step of the wrapped env with the same rule (elementwise)."""
    inner = getattr(self.env, "step_batch")  # AttributeError if the env has none
    return lambda state, action: self._step(inner, state, action)


class EpisodeWrapper(ElementwiseWrapper):
  """Counts steps, truncates at `episode_length` and keeps episode sums of reward and cost.

  Adds `info["steps"]` (int32), `info["episode_return"]` and `info["episode_cost"]`
  (float32 running sums including the current step). Truncation is set only when the
  episode was not already terminated by the env.
  """

  def __init__(self, env: Any, episode_length: int):
    super().__init__(env)
    if episode_length <= 0:
      raise ValueError(f"episode_length must be positive, got {episode_length}")
    self.episode_length = int(episode_length)

  def _init_info(self, state: State) -> State:
    info = dict(state.info)
    info["steps"] = jnp.zeros((), jnp.int32)
    info["episode_return"] = jnp.zeros((), jnp.float32)
    info["episode_cost"] = jnp.zeros((), jnp.float32)
    return state.replace(info=info)

  def reset(self, key: jax.Array) -> State:
    return self._init_info(self.env.reset(key))

  def reset_to(self, key: jax.Array, layout: Any) -> State:
    return self._init_info(self.env.reset_to(key, layout))

  def _step(self, step: Any, state: State, action: jax.Array) -> State:
    return self._count(state, step(state, action))

  def _count(self, state: State, nstate: State) -> State:
    info = dict(nstate.info)
    steps = state.info["steps"] + 1
    info["steps"] = steps
    info["episode_return"] = state.info["episode_return"] + nstate.reward
    info["episode_cost"] = state.info["episode_cost"] + nstate.cost
    truncated = (nstate.truncated | (steps >= self.episode_length)) & ~nstate.terminated
    return nstate.replace(truncated=truncated, info=info)


class ActionRepeatWrapper(ElementwiseWrapper):
  """Each step applies the action `repeat` times: one decision spans `repeat` env steps.

  Reward, cost and `metrics` are sums over the inner steps taken; obs and flags are the
  last one's. An inner step that ends the episode (`terminated` or `truncated`) is the
  last one: the state is held there, so what follows it is not counted. Why: at
  Safety-Gym's 0.02 s control step one action barely moves the robot, so the critics'
  action gaps are small; a decision spanning `repeat` steps has `repeat`-fold effects
  (action repeat, as in PlaNet/DrQ). `episode_length` is in decisions: the env's length
  divided by `repeat`, rounded down (`SGAWP` requires that `repeat` divides its length).
  """

  def __init__(self, env: Any, repeat: int):
    super().__init__(env)
    if repeat < 1:
      raise ValueError(f"action repeat must be >= 1, got {repeat}")
    self.action_repeat = int(repeat)
    self.episode_length = env.episode_length // self.action_repeat

  def _step(self, step: Any, state: State, action: jax.Array) -> State:
    n = step(state, action)
    reward, cost, metrics = n.reward, n.cost, n.metrics
    for _ in range(self.action_repeat - 1):
      live = ~n.done
      m = step(n, action)
      add = lambda tot, x: tot + jnp.where(live, x, jnp.zeros_like(x))
      reward, cost = add(reward, m.reward), add(cost, m.cost)
      metrics = jax.tree.map(add, metrics, m.metrics)
      n = _select(live, m, n)
    return n.replace(reward=reward, cost=cost, metrics=metrics)


class BudgetWrapper(ElementwiseWrapper):
  """Saute RL's state augmentation (Sootla et al. 2022): the observation gains, as its
  last entry, the share of the episode's cost budget still left,
  `z = max(1 - episode_cost / budget, 0)` (1 at reset), so a policy can condition on it.

  The reward is unchanged here; a learner that wants Saute's objective replaces it on
  transitions into `z = 0` (`SGAWPConfig.budget_in_state`). `info["budget_left"]` is z.
  """

  def __init__(self, env: Any, budget: float):
    super().__init__(env)
    if budget <= 0:
      raise ValueError(f"the cost budget must be positive, got {budget}")
    self.budget = float(budget)

  @property
  def observation_size(self) -> int:
    return self.env.observation_size + 1

  @staticmethod
  def _with(state: State, z: jax.Array) -> State:
    return state.replace(obs=jnp.concatenate([state.obs, z[..., None]], -1),
                         info=dict(state.info, budget_left=z))

  def reset(self, key: jax.Array) -> State:
    state = self.env.reset(key)
    return self._with(state, jnp.ones_like(state.reward))

  def reset_to(self, key: jax.Array, layout: Any) -> State:
    state = self.env.reset_to(key, layout)
    return self._with(state, jnp.ones_like(state.reward))

  def _step(self, step: Any, state: State, action: jax.Array) -> State:
    z = state.info["budget_left"]
    info = {k: v for k, v in state.info.items() if k != "budget_left"}
    n = step(state.replace(obs=state.obs[..., :-1], info=info), action)
    return self._with(n, jnp.maximum(z - n.cost / self.budget, 0.0))


class CostLimitTermination(ElementwiseWrapper):
  """Early termination on the cost budget (OmniSafe's `EarlyTerminatedAdapter`; Sun et
  al. 2021): once an episode's cost exceeds `limit` the episode is terminated on that
  step, whose reward becomes 0 (its cost stays). `info["budget_cost"]` is the episode's
  cost so far. Unlike OmniSafe's adapter, whose running cost is cleared only when it
  exceeds the limit, the sum starts at 0 with every episode."""

  def __init__(self, env: Any, limit: float):
    super().__init__(env)
    if not limit >= 0:
      raise ValueError(f"the cost limit must be >= 0, got {limit}")
    self.limit = float(limit)

  @staticmethod
  def _with(state: State, c: jax.Array) -> State:
    return state.replace(info=dict(state.info, budget_cost=c))

  def reset(self, key: jax.Array) -> State:
    state = self.env.reset(key)
    return self._with(state, jnp.zeros_like(state.reward))

  def reset_to(self, key: jax.Array, layout: Any) -> State:
    state = self.env.reset_to(key, layout)
    return self._with(state, jnp.zeros_like(state.reward))

  def _step(self, step: Any, state: State, action: jax.Array) -> State:
    n = step(state, action)
    c = state.info["budget_cost"] + n.cost
    over = c > self.limit
    n = n.replace(reward=jnp.where(over, jnp.zeros_like(n.reward), n.reward),
                  terminated=n.terminated | over)
    return self._with(n, c)


class VmapWrapper(Wrapper):
  """Batches `reset(keys [N, 2])` and `step(state [N], action [N, A])`."""

  def reset(self, key: jax.Array) -> State:
    return jax.vmap(self.env.reset)(key)

  def reset_to(self, key: jax.Array, layout: Any) -> State:
    return jax.vmap(self.env.reset_to)(key, layout)

  def step(self, state: State, action: jax.Array) -> State:
    # Envs with a batched step (SafetyEnv.step_batch) get the same result faster.
    batched = getattr(self.env, "step_batch", None)
    if batched is not None:
      return batched(state, action)
    return jax.vmap(self.env.step)(state, action)


def _select(done: jax.Array, new: Any, old: Any) -> Any:
  """Leaf-wise `where(done, new, old)` with `done: [N]` broadcast over trailing dims."""

  def pick(n, o):
    d = jnp.reshape(done, done.shape + (1,) * (n.ndim - done.ndim))
    return jnp.where(d, n, o)

  return jax.tree.map(pick, new, old)


class AutoResetWrapper(Wrapper):
  """Resets finished envs (of a batched env) to a fresh random layout.

  The reset runs under one `lax.cond` on `any(done)`, and only for the envs that are
  done: they are gathered in chunks of `ceil(N / RESET_CHUNKS)` (a `lax.while_loop`
  over as many chunks as needed), so the layout sampler is paid once per finished
  episode, also when staggered starts end the episodes in groups (rejection sampling
  is costly on Button: ~2.6 % of PointButton2's whole-layout draws succeed, as in
  Safety-Gym). Each env draws its reset key from its own `info["rng"]`, so results do
  not depend on which other envs finished.
  """

  RESET_CHUNKS = 8

  def _add_final(self, state: State) -> State:
    info = dict(state.info)
    zeros = jnp.zeros_like(state.reward)
    info["final_obs"] = state.obs
    info["final_return"] = zeros
    info["final_cost"] = zeros
    info["final_length"] = jnp.zeros_like(state.info["steps"])
    return state.replace(info=info)

  def reset(self, key: jax.Array) -> State:
    return self._add_final(self.env.reset(key))

  def reset_to(self, key: jax.Array, layout: Any) -> State:
    return self._add_final(self.env.reset_to(key, layout))

  def step(self, state: State, action: jax.Array) -> State:
    nstate = self.env.step(state, action)
    done = nstate.terminated | nstate.truncated
    info = dict(nstate.info)
    info["final_obs"] = nstate.obs
    info["final_return"] = jnp.where(done, nstate.info["episode_return"], 0.0)
    info["final_cost"] = jnp.where(done, nstate.info["episode_cost"], 0.0)
    info["final_length"] = jnp.where(done, nstate.info["steps"], 0)
    nstate = nstate.replace(info=info)

    def reset_some(s: State) -> State:
      """`[m]` gathered envs `s`, each reset to a fresh episode."""
      keys = jax.vmap(lambda k: jax.random.split(k)[1])(s.info["rng"])
      fresh = self.env.reset(keys)
      # Physics, obs and task bookkeeping come from the fresh episode; the step's
      # reward/cost/flags and the final-episode summaries stay with the caller.
      keep = ("final_obs", "final_return", "final_cost", "final_length")
      finfo = dict(fresh.info, **{k: s.info[k] for k in keep})
      return fresh.replace(reward=s.reward, cost=s.cost, terminated=s.terminated,
                           truncated=s.truncated, metrics=s.metrics, info=finfo)

    def do_reset(s: State) -> State:
      m = chunked.chunk_size(done.shape[0], self.RESET_CHUNKS)
      return chunked.update_rows(done, reset_some, s, s, m)

    return jax.lax.cond(jnp.any(done), do_reset, lambda s: s, nstate)


def wrap_for_training(env: Any, episode_length: int | None = None) -> AutoResetWrapper:
  """`AutoReset(Vmap(Episode(env)))`; `episode_length` defaults to the env's own."""
  length = episode_length if episode_length is not None else env.episode_length
  return AutoResetWrapper(VmapWrapper(EpisodeWrapper(env, length)))
