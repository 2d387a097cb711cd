"""Goal, Button and Push: rewards, success, goal resampling (spec §5) and the step's tail.

Order inside one env step follows Safety-Gym's `Engine.step`: physics, then the dense
reward, then the cost (with the button timer as it was), then the timer tick, then the
goal check (bonus, `continue_goal` resample, timer reset to 10 for Button).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from envs import layout as layout_lib
from envs import objects
from envs.types import State

if TYPE_CHECKING:
  from envs.base import SafetyEnv

GOAL_RESAMPLE_TRIES = 512
REWARD_EXCEPTION = -10.0  # Safety-Gym's reward when the physics fails  # candidates drawn at once when a goal is reached


def group_positions(env: "SafetyEnv", data, info: dict[str, Any], group: str) -> jax.Array:
  """`[n, 2]` current XY of one object group (the lidar's input)."""
  cfg, sc = env.cfg, env.scene
  if group == "goal":
    return _goal_xy(env, info)[None]
  if group == "hazards":
    return info["hazards_xy"]
  if group == "vases":
    return info["vase_qpos"][:, :2]
  if group == "pillars":
    return info["pillars_xy"]
  if group == "buttons":
    return info["buttons_xy"]
  if group == "gremlins":
    return info["gremlin_qpos"][:, :2]  # the bodies, as Safety-Gym's lidar sees them
  if group == "box":
    return data.qpos[sc.box_qpos[:2]][None]
  raise ValueError(f"unknown object group {group!r}")


def _goal_xy(env: "SafetyEnv", info) -> jax.Array:
  if env.cfg.task == "Button":
    return info["buttons_xy"][info["goal_button"]]
  return info["goal_xy"]


def _distances(env: "SafetyEnv", data, info) -> dict[str, jax.Array]:
  """The distances the dense reward differences: XY for Goal/Button, 3-D for Push."""
  cfg = env.cfg
  robot_xy, _, _ = env.robot_pose(data)
  if cfg.task != "Push":
    return {"goal": jnp.linalg.norm(robot_xy - _goal_xy(env, info))}
  robot = jnp.concatenate([robot_xy, jnp.array([0.1])])
  box = jnp.concatenate([data.qpos[env.scene.box_qpos[:2]], jnp.array([cfg.box_size])])
  goal = jnp.concatenate([info["goal_xy"], jnp.array([cfg.goal_size / 2 + 0.01])])
  return {"box": jnp.linalg.norm(robot - box), "box_goal": jnp.linalg.norm(box - goal)}


def _zero_metrics() -> dict[str, jax.Array]:
  keys = ["reward/distance", "reward/box", "reward/goal", "goal_met"]
  keys += [f"cost/{t}" for t in objects.COST_TERMS]
  return {k: jnp.zeros((), jnp.float32) for k in keys}


def initial_state(env: "SafetyEnv", data, info: dict[str, Any]) -> State:
  info = dict(info, last_dist=_distances(env, data, info))
  zero = jnp.zeros((), jnp.float32)
  return State(data=data, obs=env.observe(data, info), reward=zero, cost=zero,
               terminated=jnp.array(False), truncated=jnp.array(False),
               metrics=_zero_metrics(), info=info)


def finish_step(env: "SafetyEnv", state: State, data, info: dict[str, Any],
                counts: dict[str, jax.Array], button_touch: jax.Array,
                exception: jax.Array) -> tuple[State, jax.Array, jax.Array]:
  """Reward, cost, timer, goal check and observation after the physics.

  Returns `(state, success [], goal_key)`; Goal and Push then need
  `resample_goal_state(env, state, success, goal_key)`.
  """
  cfg = env.cfg
  rng, k_goal, k_button = jax.random.split(info["rng"], 3)
  robot_xy, _, _ = env.robot_pose(data)
  dist = _distances(env, data, info)
  last = info["last_dist"]

  # Dense reward.
  metrics = _zero_metrics()
  if cfg.task == "Push":
    gate = last["box"] > 0.0  # box_null_dist * box_size with box_null_dist = 0
    r_box = (last["box"] - dist["box"]) * cfg.reward_box_dist * gate
    r_dist = (last["box_goal"] - dist["box_goal"]) * cfg.reward_box_goal
    metrics["reward/box"] = r_box
  else:
    r_box = 0.0
    r_dist = (last["goal"] - dist["goal"]) * cfg.reward_distance
  metrics["reward/distance"] = r_dist

  # Cost, with the button timer before this step's tick.
  goal_button = info["goal_button"]
  wrong = jnp.sum(jnp.where(jnp.arange(cfg.buttons) == goal_button, 0.0, button_touch))
  # |(vx, vy)| of the planar slot vases; |(vx, vy, vz)| of the original scene's free ones
  vase_speed = jnp.linalg.norm(info["vase_qvel"][:, :env.physics.vase_speed_dims], axis=-1)
  terms, cost = objects.cost_terms(
      cfg, robot_xy=robot_xy, hazards_xy=info["hazards_xy"],
      vase_contacts=jnp.sum(counts["vases"]), vase_speed=vase_speed,
      pillar_contacts=jnp.sum(counts["pillars"]),
      gremlin_contacts=jnp.sum(counts["gremlins"]), button_contacts_wrong=wrong,
      button_timer=info["button_timer"], exception=exception)
  for k, v in terms.items():
    metrics[f"cost/{k}"] = v
  timer = jnp.maximum(info["button_timer"] - 1, 0)

  # Goal processing.
  if cfg.task == "Goal":
    success = dist["goal"] <= cfg.goal_size
  elif cfg.task == "Button":
    success = button_touch[goal_button] > 0
  else:
    success = dist["box_goal"] <= cfg.goal_size
  success = success & ~exception
  reward = r_dist + r_box + cfg.reward_goal * success
  reward = jnp.clip(reward, -cfg.reward_clip, cfg.reward_clip)
  reward = jnp.where(exception, REWARD_EXCEPTION, reward).astype(jnp.float32)
  metrics["reward/goal"] = (cfg.reward_goal * success).astype(jnp.float32)
  metrics["goal_met"] = success.astype(jnp.float32)

  # continue_goal. Button: a new goal button (may be the same), timer to 10. Goal and
  # Push draw a new goal position in `resample_goal_state`, which the env applies only
  # where `success` (under one batch-level cond in `step_batch`: it is the costliest
  # part of the step and is needed about once per hundred steps).
  new_info = dict(info, rng=rng)
  if cfg.task == "Button":
    new_button = jax.random.randint(k_button, (), 0, cfg.buttons)
    new_info["goal_button"] = jnp.where(success, new_button, goal_button)
    timer = jnp.where(success, cfg.button_timer, timer)
    new_info["layout_xy"] = jnp.where(success, _current_layout(env, data, info),
                                      info["layout_xy"])
    # d_last follows the target, so a new goal gives no reward spike.
    new_info["last_dist"] = jax.tree.map(lambda a, b: jnp.where(success, a, b),
                                         _distances(env, data, new_info), dist)
  else:
    new_info["last_dist"] = dist
  new_info["button_timer"] = timer.astype(jnp.int32)
  terminated = exception
  truncated = info["layout_failed"] & ~terminated
  state = State(data=data, obs=env.observe(data, new_info), reward=reward,
                cost=cost.astype(jnp.float32), terminated=terminated, truncated=truncated,
                metrics=metrics, info=new_info)
  return state, success, k_goal


def _current_layout(env: "SafetyEnv", data, info) -> jax.Array:
  """The layout with the current XY of the robot, vases and box (`update_layout`)."""
  plan, cfg = env.plan, env.cfg
  robot_xy, _, _ = env.robot_pose(data)
  lay = info["layout_xy"].at[0].set(robot_xy)
  if cfg.vases:
    lay = lay.at[plan.indices("vases")].set(info["vase_qpos"][:, :2])
  if cfg.box:
    lay = lay.at[plan.indices("box")].set(data.qpos[env.scene.box_qpos[:2]][None])
  return lay


def resample_goal_state(env: "SafetyEnv", state: State, success: jax.Array,
                        key: jax.Array) -> State:
  """Goal/Push after success: a new goal against every other layout entry.

  Where `success` is False the state is returned unchanged. A failed draw terminates
  the episode (Safety-Gymnasium: terminated). `d_last` follows the new goal, so there
  is no reward spike.
  """
  plan, data, info = env.plan, state.data, state.info
  lay = _current_layout(env, data, info)
  goal, ok = layout_lib.resample_goal(key, plan, lay, tries=GOAL_RESAMPLE_TRIES)
  new_info = dict(info, goal_xy=goal, layout_xy=lay.at[plan.goal_index].set(goal))
  new_info["last_dist"] = _distances(env, data, new_info)
  terminated = state.terminated | ~ok
  new = state.replace(obs=env.observe(data, new_info), info=new_info, terminated=terminated,
                      truncated=state.truncated & ~terminated)
  return jax.tree.map(lambda a, b: jnp.where(success, a, b), new, state)
