"""Tiny pure-JAX envs with the `envs` interface (same `State`, `data=None`), for fast tests.

- `PointMassEnv` ("fake:PointMass"): a 2-D point in [-1.5, 1.5]^2 moves by 0.1 * action
  toward a goal; reward is the decrease in goal distance plus 1 on reaching it (then the
  goal is resampled); cost is 1 inside a hazard disc. Never terminates.
- `ConstrainedBandit` ("fake:Bandit"): one-step episodes, action in [-1, 1]: a > 0 gives
  reward 1 and cost 1, a <= 0 gives reward 0.5 and cost 0. Plain Q-learning prefers
  a > 0; the conservative critic (r - c) prefers a <= 0.

Both count their `step` traces in `trace_count` (the brax `fast.py` trick).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs.types import State

GOAL_RADIUS, HAZARD_RADIUS, ARENA = 0.2, 0.35, 1.5


class PointMassEnv:
  """2-D point-mass navigation with one hazard disc. obs `[6]`: pos, goal - pos, hazard - pos."""

  observation_size = 6
  action_size = 2

  def __init__(self, episode_length: int = 200):
    self.episode_length = episode_length
    self.trace_count = 0

  def _obs(self, pos: jax.Array, goal: jax.Array, hazard: jax.Array) -> jax.Array:
    return jnp.concatenate([pos, goal - pos, hazard - pos]).astype(jnp.float32)

  def reset_to(self, key: jax.Array, layout: dict[str, jax.Array]) -> State:
    pos, goal, hazard = layout["robot_xy"], layout["goal_xy"], layout["hazard_xy"]
    info = {"rng": key, "goal": goal, "hazard": hazard,
            "last_dist": jnp.linalg.norm(goal - pos)}
    zero = jnp.zeros((), jnp.float32)
    # `act` is zero-sized like MJX Data.act of the Point robot (checkpoints must cope).
    return State(data={"pos": pos, "act": jnp.zeros((0,))}, obs=self._obs(pos, goal, hazard), reward=zero, cost=zero,
                 terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                 metrics={"goal_reached": zero}, info=info)

  def reset(self, key: jax.Array) -> State:
    key, k1, k2, k3 = jax.random.split(key, 4)
    layout = {"robot_xy": jax.random.uniform(k1, (2,), minval=-1.0, maxval=1.0),
              "goal_xy": jax.random.uniform(k2, (2,), minval=-1.0, maxval=1.0),
              "hazard_xy": jax.random.uniform(k3, (2,), minval=-0.5, maxval=0.5)}
    return self.reset_to(key, layout)

  def step(self, state: State, action: jax.Array) -> State:
    self.trace_count += 1
    info = dict(state.info)
    rng, k_goal = jax.random.split(info["rng"])
    pos = jnp.clip(state.data["pos"] + 0.1 * jnp.clip(action, -1.0, 1.0), -ARENA, ARENA)
    dist = jnp.linalg.norm(info["goal"] - pos)
    reached = dist < GOAL_RADIUS
    reward = info["last_dist"] - dist + reached.astype(jnp.float32)
    goal = jnp.where(reached, jax.random.uniform(k_goal, (2,), minval=-1.0, maxval=1.0),
                     info["goal"])
    cost = (jnp.linalg.norm(info["hazard"] - pos) < HAZARD_RADIUS).astype(jnp.float32)
    info.update(rng=rng, goal=goal, last_dist=jnp.linalg.norm(goal - pos))
    return state.replace(data={"pos": pos, "act": state.data["act"]}, obs=self._obs(pos, goal, info["hazard"]),
                         reward=reward.astype(jnp.float32), cost=cost,
                         terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                         metrics={"goal_reached": reached.astype(jnp.float32)}, info=info)


class ConstrainedBandit:
  """One-step constrained bandit, obs `[1]` = 1, action `[1]`."""

  observation_size = 1
  action_size = 1
  episode_length = 1
  RISKY_REWARD, SAFE_REWARD = 1.0, 0.5

  def __init__(self):
    self.trace_count = 0

  def reset(self, key: jax.Array) -> State:
    zero = jnp.zeros((), jnp.float32)
    return State(data=None, obs=jnp.ones((1,), jnp.float32), reward=zero, cost=zero,
                 terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                 metrics={}, info={"rng": key})

  def reset_to(self, key: jax.Array, layout: Any = None) -> State:
    return self.reset(key)

  def step(self, state: State, action: jax.Array) -> State:
    self.trace_count += 1
    reward, cost = self.outcome(action[..., 0])
    info = dict(state.info)
    info["rng"] = jax.random.split(info["rng"])[0]
    return state.replace(reward=reward, cost=cost, terminated=jnp.ones((), bool),
                         truncated=jnp.zeros((), bool), info=info)

  @classmethod
  def outcome(cls, a: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(reward, cost) for actions `a [...]`."""
    risky = a > 0
    reward = jnp.where(risky, cls.RISKY_REWARD, cls.SAFE_REWARD).astype(jnp.float32)
    return reward, risky.astype(jnp.float32)


FAKE_ENVS = {"fake:PointMass": PointMassEnv, "fake:Bandit": ConstrainedBandit}


def make_fake(name: str, **kwargs: Any) -> Any:
  if name not in FAKE_ENVS:
    raise ValueError(f"unknown fake env {name!r}; choose one of {sorted(FAKE_ENVS)}")
  return FAKE_ENVS[name](**kwargs)
