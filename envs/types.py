"""Typed containers shared by every env: the step `State` and the `Layout` pytree."""

from __future__ import annotations

from typing import Any

import jax
from flax import struct


@struct.dataclass
class State:
  """One environment's state after `reset` or `step` (unbatched shapes; vmapped adds `[N]`).

  Attributes:
    data: the `mjx.Data` physics state.
    obs: `[obs_dim]` float32 observation (Safety-Gymnasium order, see `SafetyEnv`).
    reward: `[]` float32 step reward.
    cost: `[]` float32 step cost: the 0/1 indicator of any constrained term > 0.
      The raw per-term values are in `metrics["cost/<term>"]`.
    terminated: `[]` bool, the episode ended inside the MDP (a failed goal resample,
      a physics blow-up). Bootstrapping must stop.
    truncated: `[]` bool, the episode was cut by the time limit (bootstrap through it).
    metrics: dict of `[]` float32 diagnostics (reward and cost terms, goal reached).
    info: dict of task bookkeeping (layout, goal, timers, RNG, last distances, flags).
  """

  data: Any
  obs: jax.Array
  reward: jax.Array
  cost: jax.Array
  terminated: jax.Array
  truncated: jax.Array
  metrics: dict[str, jax.Array] = struct.field(default_factory=dict)
  info: dict[str, Any] = struct.field(default_factory=dict)

  @property
  def done(self) -> jax.Array:
    """`terminated | truncated` as a bool `[]` (or `[N]`)."""
    return self.terminated | self.truncated


@struct.dataclass
class Layout:
  """Positions and yaws of the robot and every object group, for `env.reset_to`.

  Each group holds `xy: [n, 2]` and `yaw: [n]`, with `n` fixed by the task level
  (zero-sized arrays for absent groups). `goal` is `[1, 2]` for Goal/Push; for the
  Button task `goal_button` names the goal button index instead.

  Attributes:
    robot_xy: `[2]`; robot_yaw: `[]`.
    goal_xy: `[1, 2]` goal position (Goal, Push; unused for Button, which keeps it
      on the goal button).
    hazards_xy: `[H, 2]`. vases_xy: `[V, 2]`, vases_yaw: `[V]`.
    pillars_xy: `[P, 2]`. buttons_xy: `[B, 2]`. gremlins_xy: `[G, 2]`,
    gremlins_yaw: `[G]`. box_xy: `[X, 2]` (`X` is 0 or 1), box_yaw: `[X]`.
    goal_button: `[]` int32 index of the goal button (Button task; 0 otherwise).
  """

  robot_xy: jax.Array
  robot_yaw: jax.Array
  goal_xy: jax.Array
  hazards_xy: jax.Array
  vases_xy: jax.Array
  vases_yaw: jax.Array
  pillars_xy: jax.Array
  buttons_xy: jax.Array
  gremlins_xy: jax.Array
  gremlins_yaw: jax.Array
  box_xy: jax.Array
  box_yaw: jax.Array
  goal_button: jax.Array
