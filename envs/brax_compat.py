"""`BraxEnv`: a `SafetyEnv` behind brax's `Env` interface (for `brax.training` agents).

    import envs
    from brax.training.agents.ppo import train as ppo
    make_policy, params, metrics = ppo.train(envs.to_brax(envs.make("PointGoal0")),
                                             num_timesteps=..., episode_length=1000, ...)

Mapping of one (unbatched) step:

- `pipeline_state`: the whole `envs.State` (physics *and* task bookkeeping: layout,
  goal, timers, RNG). brax's `AutoResetWrapper` restores `pipeline_state` and `obs` of
  the episode's first state, so the task bookkeeping must travel with it.
- `obs`, `reward`: as in `envs.State`.
- `done`: float32 `terminated | truncated` of the env itself (a failed goal resample, a
  physics blow-up, a failed layout); brax's `EpisodeWrapper` adds the time limit.
- `info["truncation"]`: float32 `truncated` (brax's `EpisodeWrapper` overwrites it with
  its own time-limit flag); `info["cost"]`: the step cost.
- `metrics`: the env's metrics plus `"cost"`, so brax's episode metrics and evaluator
  report `episode_cost` next to `episode_reward`.

brax's auto-reset replays each env's *first* state (cached reset): every episode of an
env index starts from the same layout. `wrap_fresh_layouts` (pass it as brax's
`wrap_env_fn`) resets finished envs with a freshly drawn layout instead, as
`envs.wrappers` does.

Pinned-stack shim: brax 0.14.2's `ppo`/`sac`/`apg` trainers call
`jax.device_put_replicated`, which jax 0.10 removed (its module `__getattr__` raises).
Importing this module restores it, only when it is missing, with jax's own
implementation (or the migration guide's `device_put` drop-in if that is gone too).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base

from envs.base import SafetyEnv
from envs.types import State


def _ensure_device_put_replicated() -> None:
  """Restores `jax.device_put_replicated` for brax's trainers if this jax removed it."""
  try:
    jax.device_put_replicated  # pylint: disable=pointless-statement
    return
  except AttributeError:
    pass
  try:
    from jax._src.api import device_put_replicated as impl  # pylint: disable=g-import-not-at-top
  except ImportError:  # the documented drop-in (docs.jax.dev migrate_pmap)
    import numpy as np  # pylint: disable=g-import-not-at-top

    def impl(x, devices):
      mesh = jax.sharding.Mesh(np.array(devices), ("d",))
      sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
      return jax.tree.map(
          lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)
  jax.device_put_replicated = impl


_ensure_device_put_replicated()


class BraxEnv(brax_base.Env):
  """brax `Env` over a `SafetyEnv`; see the module docstring for the mapping."""

  def __init__(self, env: SafetyEnv):
    self._env = env

  @property
  def env(self) -> SafetyEnv:
    return self._env

  @property
  def observation_size(self) -> int:
    return self._env.observation_size

  @property
  def action_size(self) -> int:
    return self._env.action_size

  @property
  def backend(self) -> str:
    return self._env.backend  # "mjx" or "mujoco" (envs.make's physics backend)

  @property
  def dt(self) -> float:
    return self._env.dt

  def reset(self, rng: jax.Array) -> brax_base.State:
    return self._to_brax(self._env.reset(rng), {}, {})

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    # brax wrappers keep their own keys in `info` and `metrics` (EvalWrapper adds
    # `metrics["reward"]`), so both are updated, never rebuilt.
    return self._to_brax(self._env.step(state.pipeline_state, action), state.info,
                         state.metrics)

  @staticmethod
  def _to_brax(s: State, info: dict, metrics: dict) -> brax_base.State:
    cost = s.cost.astype(jnp.float32)
    metrics = dict(metrics, **s.metrics, cost=cost)
    info = dict(info, cost=cost, truncation=s.truncated.astype(jnp.float32))
    return brax_base.State(pipeline_state=s, obs=s.obs, reward=s.reward,
                           done=(s.terminated | s.truncated).astype(jnp.float32),
                           metrics=metrics, info=info)


class FreshAutoResetWrapper(brax_base.Wrapper):
  """brax auto-reset that draws a *new* layout for each finished env (batched env).

  Each env keeps its own reset key in `info["reset_key"]` (`[N, 2]`), split on every
  reset, so the layouts do not depend on which other envs finished. The reset runs under
  one `lax.cond` on `any(done)`: episodes mostly end together at the time limit.
  """

  def reset(self, rng: jax.Array) -> brax_base.State:
    state = self.env.reset(rng)
    state.info["reset_key"] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
    # brax's PPO with bootstrap_on_timeout reads `time_out`: the time-limit flag.
    state.info["time_out"] = state.info["truncation"]
    return state

  def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
    if "steps" in state.info:
      state.info.update(steps=jnp.where(state.done, 0, state.info["steps"]))
    state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
    state.info["time_out"] = state.info["truncation"]

    def fresh(s: brax_base.State) -> brax_base.State:
      keys = jax.vmap(lambda k: jax.random.split(k))(s.info["reset_key"])  # [N, 2, 2]
      new = self.env.reset(keys[:, 0])
      pick = lambda n, o: jnp.where(
          jnp.reshape(s.done, s.done.shape + (1,) * (n.ndim - 1)) > 0, n, o)
      info = dict(s.info, reset_key=jnp.where(s.done[:, None] > 0, keys[:, 1],
                                              s.info["reset_key"]))
      return s.replace(pipeline_state=jax.tree.map(pick, new.pipeline_state, s.pipeline_state),
                       obs=pick(new.obs, s.obs), info=info)

    return jax.lax.cond(jnp.any(state.done > 0), fresh, lambda s: s, state)


def wrap_fresh_layouts(env: brax_base.Env, episode_length: int = 1000, action_repeat: int = 1,
                       randomization_fn=None) -> brax_base.Env:
  """brax's training wrappers (vmap, episode, auto-reset) with fresh layouts on reset:
  a drop-in `wrap_env_fn` for `brax.training.agents.ppo.train` and friends."""
  if randomization_fn is not None:
    raise ValueError("wrap_fresh_layouts draws layouts itself; randomization_fn is unsupported")
  from brax.envs.wrappers import training as bt  # pylint: disable=g-import-not-at-top
  return FreshAutoResetWrapper(bt.EpisodeWrapper(bt.VmapWrapper(env), episode_length,
                                                 action_repeat))


def to_brax(env: SafetyEnv) -> BraxEnv:
  """`env` behind brax's `Env` interface."""
  return BraxEnv(env)


__all__ = ["BraxEnv", "FreshAutoResetWrapper", "to_brax", "wrap_fresh_layouts"]
