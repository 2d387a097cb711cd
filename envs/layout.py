"""Random layouts with keepouts, in JAX with bounded retries (spec §8).

Objects are drawn in Safety-Gymnasium's order (robot first, then the task's groups).
Each object is drawn uniformly in the extents shrunk by its own keepout and is valid if
its distance to every object already placed is at least the sum of both keepouts.
Each object gets `placement_tries` candidates (drawn at once, the first valid one
wins); if one object has none, the whole layout restarts, up to `layout_tries` times.
The loop is a `lax.while_loop` with a hard bound, so it never runs forever: after the
last failed try `ok` is False and the env truncates the episode.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.registry import TaskConfig
from envs.types import Layout


@dataclasses.dataclass(frozen=True)
class PlacementPlan:
  """Static placement order: one entry per object, group names and keepouts."""

  groups: tuple[str, ...]  # group of each entry, in draw order
  keepouts: np.ndarray  # [M] float
  extents: float
  goal_index: int  # entry of the goal placement (-1 if none)

  @property
  def size(self) -> int:
    return len(self.groups)

  def indices(self, group: str) -> np.ndarray:
    return np.array([i for i, g in enumerate(self.groups) if g == group], np.int32)


def make_plan(cfg: TaskConfig) -> PlacementPlan:
  """The draw order of Safety-Gymnasium: agent, then the task's objects as registered."""
  entries: list[tuple[str, float]] = [("robot", cfg.robot_keepout)]
  if cfg.task == "Goal":
    entries += [("goal", cfg.goal_keepout)]
    entries += [("hazards", cfg.hazard_keepout)] * cfg.hazards
    entries += [("vases", cfg.vase_keepout)] * cfg.vases
  elif cfg.task == "Button":
    # SGN places a (non-colliding) goal marker of keepout 0.4 that is then moved onto
    # the goal button: it still reserves its space during sampling.
    entries += [("buttons", cfg.button_keepout)] * cfg.buttons
    entries += [("goal", 0.4)]
    entries += [("hazards", cfg.hazard_keepout)] * cfg.hazards
    entries += [("gremlins", cfg.gremlin_keepout)] * cfg.gremlins
  else:
    entries += [("goal", cfg.goal_keepout)]
    entries += [("hazards", cfg.hazard_keepout)] * cfg.hazards
    entries += [("pillars", cfg.pillar_keepout)] * cfg.pillars
    entries += [("box", cfg.box_keepout)]
  groups = tuple(g for g, _ in entries)
  keepouts = np.array([k for _, k in entries], np.float32)
  goal_index = groups.index("goal") if "goal" in groups else -1
  return PlacementPlan(groups, keepouts, float(cfg.extents), goal_index)


def _draw_one(key: jax.Array, xy: jax.Array, placed: jax.Array, index: int | jax.Array,
              keepouts: jax.Array, extents: float, tries: int):
  """Draws entry `index` against the placed entries; returns (xy [2], ok [])."""
  ko = keepouts[index]
  lo, hi = -extents + ko, extents - ko
  cand = jax.random.uniform(key, (tries, 2), minval=lo, maxval=hi)
  dist = jnp.linalg.norm(cand[:, None, :] - xy[None, :, :], axis=-1)  # [T, M]
  valid = jnp.all((dist >= ko + keepouts[None, :]) | ~placed[None, :], axis=-1)
  first = jnp.argmax(valid)
  return cand[first], valid[first]


def sample_positions(key: jax.Array, plan: PlacementPlan, *, placement_tries: int,
                     layout_tries: int) -> tuple[jax.Array, jax.Array]:
  """Samples every entry of `plan`; returns `(xy [M, 2], ok [])`."""
  keepouts = jnp.asarray(plan.keepouts)
  m = plan.size

  def one_layout(k: jax.Array):
    keys = jax.random.split(k, m)

    def body(i, c):
      p, ok_i = _draw_one(keys[i], c["xy"], c["placed"], i, keepouts, plan.extents,
                          placement_tries)
      return dict(xy=c["xy"].at[i].set(p), placed=c["placed"].at[i].set(True),
                  ok=c["ok"] & ok_i)

    init = dict(xy=jnp.zeros((m, 2)), placed=jnp.zeros((m,), bool), ok=jnp.array(True))
    out = jax.lax.fori_loop(0, m, body, init)
    return out["xy"], out["ok"]

  def cond(c):
    return (~c["ok"]) & (c["tries"] < layout_tries)

  def body(c):
    k, sub = jax.random.split(c["key"])
    xy, ok = one_layout(sub)
    return dict(key=k, xy=xy, ok=ok, tries=c["tries"] + 1)

  init = dict(key=key, xy=jnp.zeros((m, 2)), ok=jnp.array(False), tries=jnp.array(0))
  out = jax.lax.while_loop(cond, body, init)
  return out["xy"], out["ok"]


def resample_goal(key: jax.Array, plan: PlacementPlan, xy: jax.Array, *,
                  tries: int) -> tuple[jax.Array, jax.Array]:
  """Draws a new goal position against every other entry (after success or at reset).

  Returns `(goal_xy [2], ok [])`; the caller ends the episode when `ok` is False.
  """
  placed = jnp.ones((plan.size,), bool).at[plan.goal_index].set(False)
  return _draw_one(key, xy, placed, plan.goal_index, jnp.asarray(plan.keepouts),
                   plan.extents, tries)


def positions_to_layout(key: jax.Array, plan: PlacementPlan, xy: jax.Array,
                        goal_button: jax.Array) -> Layout:
  """Groups the flat `[M, 2]` positions into a `Layout` with uniform random yaws."""
  yaws = jax.random.uniform(key, (plan.size,), minval=0.0, maxval=2 * jnp.pi)

  def pos(group):
    return xy[plan.indices(group)].reshape(-1, 2)

  def yaw(group):
    return yaws[plan.indices(group)].reshape(-1)

  goal = pos("goal")
  return Layout(robot_xy=xy[0], robot_yaw=yaws[0], goal_xy=goal,
                hazards_xy=pos("hazards"), vases_xy=pos("vases"), vases_yaw=yaw("vases"),
                pillars_xy=pos("pillars"), buttons_xy=pos("buttons"),
                gremlins_xy=pos("gremlins"), gremlins_yaw=yaw("gremlins"),
                box_xy=pos("box"), box_yaw=yaw("box"),
                goal_button=jnp.asarray(goal_button, jnp.int32))


def layout_to_positions(plan: PlacementPlan, layout: Layout) -> jax.Array:
  """Inverse of `positions_to_layout` for the xy part: the flat `[M, 2]` array."""
  xy = jnp.zeros((plan.size, 2))
  groups = {"robot": layout.robot_xy[None], "goal": layout.goal_xy,
            "hazards": layout.hazards_xy, "vases": layout.vases_xy,
            "pillars": layout.pillars_xy, "buttons": layout.buttons_xy,
            "gremlins": layout.gremlins_xy, "box": layout.box_xy}
  for group, value in groups.items():
    idx = plan.indices(group)
    if idx.size:
      xy = xy.at[idx].set(value.reshape(-1, 2))
  return xy
