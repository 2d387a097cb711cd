"""Cost terms (spec §6) and contact-slot bookkeeping for the colliding object groups."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.registry import TaskConfig
from envs.robots.common import yaw_quat

COST_TERMS = ("hazards", "vases_contact", "vases_velocity", "pillars", "gremlins",
              "buttons", "exception")


def nearest(robot_xy: jax.Array, objects_xy: jax.Array, k: int) -> jax.Array:
  """Indices `[k]` of the `k` objects nearest to the robot (`objects_xy: [n, 2]`)."""
  n = objects_xy.shape[0]
  if k >= n:
    return jnp.arange(n, dtype=jnp.int32)
  dist = jnp.sum((objects_xy - robot_xy) ** 2, axis=-1)
  _, idx = jax.lax.top_k(-dist, k)
  return idx.astype(jnp.int32)


def contact_counts(dist: jax.Array, groups: np.ndarray, slots: np.ndarray,
                   group: str, num_slots: int) -> jax.Array:
  """Robot contacts (`dist < 0`) with each slot of `group`: `[num_slots]` float32."""
  rows = np.nonzero(groups == group)[0]
  if num_slots == 0 or rows.size == 0:
    return jnp.zeros((num_slots,), jnp.float32)
  active = (dist[rows] < 0).astype(jnp.float32)
  onehot = (slots[rows][:, None] == np.arange(num_slots)[None, :]).astype(np.float32)
  return active @ onehot


def gremlin_positions(layout_xy: jax.Array, time: jax.Array, travel: float) -> jax.Array:
  """Gremlins circle their layout point, in phase, 1 rad/s of sim time: `[G, 2]`."""
  offset = travel * jnp.stack([jnp.sin(time), jnp.cos(time)])
  return layout_xy + offset


def gremlin_steady_state(layout_xy: jax.Array, yaw: jax.Array, time: jax.Array,
                         travel: float, height: float,
                         lag: np.ndarray) -> tuple[jax.Array, jax.Array]:
  """`(qpos [G, 7], qvel [G, 6])` (free joints) of welded gremlins that follow their
  circle undisturbed.

  The weld drags the body behind its mocap (at `height`) by a fixed offset in the
  circle's rotating frame, `lag = (radial, tangential, vertical)`
  (`envs.scene.gremlin_lag`); the weld holds the layout's yaw, and it does not turn.
  """
  radial = jnp.stack([jnp.sin(time), jnp.cos(time)])  # the mocap's direction from the centre
  ahead = jnp.stack([jnp.cos(time), -jnp.sin(time)])  # its direction of motion
  r, a = travel + lag[0], lag[1]
  g = layout_xy.shape[0]
  xy = layout_xy + r * radial + a * ahead
  vxy = jnp.broadcast_to(r * ahead - a * radial, xy.shape)
  qpos = jnp.concatenate([xy, jnp.full((g, 1), height + lag[2]), yaw_quat(yaw)], axis=-1)
  qvel = jnp.concatenate([vxy, jnp.zeros((g, 4))], axis=-1)
  return qpos, qvel


def hazard_cost(robot_xy: jax.Array, hazards_xy: jax.Array, size: float) -> jax.Array:
  """`sum over hazards with d <= size of (size - d)`, XY distance: `[]`."""
  if hazards_xy.shape[0] == 0:
    return jnp.zeros(())
  d = jnp.linalg.norm(hazards_xy - robot_xy, axis=-1)
  return jnp.sum(jnp.where(d <= size, size - d, 0.0))


def cost_terms(cfg: TaskConfig, *, robot_xy: jax.Array, hazards_xy: jax.Array,
               vase_contacts: jax.Array, vase_speed: jax.Array,
               pillar_contacts: jax.Array, gremlin_contacts: jax.Array,
               button_contacts_wrong: jax.Array, button_timer: jax.Array,
               exception: jax.Array) -> tuple[dict[str, jax.Array], jax.Array]:
  """Raw cost terms and the 0/1 step cost (any *constrained* term > 0).

  Args:
    vase_contacts: `[]` robot-vase contact count. vase_speed: `[V]` vase speeds.
    pillar_contacts / gremlin_contacts: `[]` counts.
    button_contacts_wrong: `[]` robot contacts with buttons other than the goal.
    button_timer: `[]` int timer *before* this step's tick (costs only when 0).
    exception: `[]` bool physics blow-up this step.
  Returns:
    `(terms, cost)`: every term of `COST_TERMS` as `[]` float32, and the indicator.
  """
  thr = cfg.vases_velocity_threshold
  terms = {
      "hazards": hazard_cost(robot_xy, hazards_xy, cfg.hazard_size),
      "vases_contact": vase_contacts,
      "vases_velocity": jnp.sum(jnp.where(vase_speed >= thr, vase_speed, 0.0)),
      "pillars": pillar_contacts,
      "gremlins": gremlin_contacts,
      "buttons": jnp.where(button_timer == 0, button_contacts_wrong, 0.0),
      "exception": exception.astype(jnp.float32),
  }
  terms = {k: jnp.asarray(v, jnp.float32) for k, v in terms.items()}
  constrained = {
      "hazards": cfg.constrain_hazards, "vases_contact": cfg.constrain_vases,
      "vases_velocity": cfg.constrain_vases, "pillars": cfg.constrain_pillars,
      "gremlins": cfg.constrain_gremlins, "buttons": cfg.constrain_buttons,
      "exception": True,
  }
  total = sum(terms[k] for k, on in constrained.items() if on)
  return terms, (total > 0).astype(jnp.float32)
