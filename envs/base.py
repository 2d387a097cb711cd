"""`SafetyEnv`: one Safety-Gym navigation task as pure `reset` / `reset_to` / `step`."""

from __future__ import annotations

import hashlib
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np

from envs import layout as layout_lib
from envs import objects, registry, scene as scene_lib, tasks
from envs.lidar import pseudo_lidar
from envs.physics import Physics
from envs.registry import TaskConfig
from envs.robots import ROBOTS
from envs.robots.common import yaw_quat
from envs.types import Layout, State

MAX_ABS_QVEL = 1e3
"""Joint speeds (rad/s or m/s) past which a step counts as a physics blow-up. MuJoCo
itself warns only past 1e10, and the steps just before its warning can be finite but
huge: DoggoButton2 under the C backend stored next observations of 1e7-1e8 one step
before MuJoCo's warning, which diverged an off-policy critic. A trained Doggo's hinge
speeds stay under ~60 rad/s (99.9th percentile of 600k stored transitions); no robot
or object of the suite moves near 1e3."""


class SafetyEnv:
  """A Safety-Gym navigation task on MJX (JAX backend).

  Observation (float32, Safety-Gymnasium order): the robot sensors first, then one
  16-bin pseudo-lidar per observed group in `cfg.lidar_groups` order. For Point:
  accelerometer [0:3], velocimeter [3:6], gyro [6:9], magnetometer [9:12], then
  lidars of 16 each, e.g. PointGoal2 goal [12:28], hazards [28:44], vases [44:60];
  PointButton1/2 buttons, goal, hazards, gremlins; PointPush1/2 goal, hazards,
  pillars, box. `observation_layout()` returns the exact index ranges.

  Actions are `[action_size]` in [-1, 1]; they are clipped, and non-finite entries are
  replaced by 0 (documented choice: a NaN action must never reach the physics).
  The step cost is the 0/1 indicator of any constrained term; raw terms are in
  `metrics["cost/<term>"]`. `terminated` marks a failed goal resample or a physics
  blow-up (a non-finite state or a joint speed past `MAX_ABS_QVEL`; then
  `info["physics_error"]` is True and the state is kept finite); the
  time limit is the episode wrapper's job (`envs.wrappers`).
  """

  def __init__(self, cfg: TaskConfig, backend: str = "mjx", scene: str = "mjx"):
    self.cfg = cfg
    self.backend, self.scene_name = backend, scene
    self.robot = ROBOTS[cfg.robot]
    if backend == "mjx" and scene != "mjx":
      raise ValueError(f"scene={scene!r} needs backend='mujoco' (MJX steps only the "
                       "'mjx' scene)")
    self.scene = scene_lib.build_scene(cfg)
    self.mj_model: mujoco.MjModel = self.scene.mj_model
    self.plan = layout_lib.make_plan(cfg)
    self.episode_length = cfg.episode_length
    self.action_size = self.robot.action_size
    self.dt = self.robot.timestep * cfg.num_steps_physics
    if backend == "mjx":
      self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
      self.physics = Physics(cfg, self.scene, self.mjx_model)
      self._data0 = self.physics.init_data()
    else:
      from envs import cpu_physics  # pylint: disable=g-import-not-at-top
      self.mjx_model = None
      self.physics = cpu_physics.make_physics(cfg, self.scene, scene)
      self.scene = self.physics.scene
      self.mj_model = self.scene.mj_model

  # ---- public API ---------------------------------------------------------------

  def fingerprint(self) -> dict[str, str]:
    """What decides this env's dynamics and scoring, so that a run records the scene it
    trained on: `backend`, `scene`, `model` (a hash of every MuJoCo model the physics
    steps, in MuJoCo's binary format: geometry, contact and solver parameters) and `task`
    (`envs.registry.task_digest` of the `TaskConfig`: rewards, costs, layout, episode
    length). Two envs with equal fingerprints step and score alike; a MuJoCo version
    change alters `model`."""
    if self.backend == "mjx":
      models = [self.mj_model, self.physics.light_mj]
    else:
      models = [m for m in (self.physics.model, self.physics.light) if m is not None]
    h = hashlib.sha256()
    for m in models:
      buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
      mujoco.mj_saveModel(m, None, buf)
      h.update(buf.tobytes())
    task = registry.task_digest(self.cfg)
    return {"backend": self.backend, "scene": self.scene_name,
            "model": h.hexdigest()[:16], "task": task}

  @property
  def observation_size(self) -> int:
    return self.robot.sensor_size + self.cfg.lidar_bins * len(self.cfg.lidar_groups)

  def observation_layout(self) -> dict[str, tuple[int, int]]:
    """Name -> `(start, stop)` index range of each part of the observation."""
    parts = list(self.robot.sensor_layout)
    parts += [(f"{g}_lidar", self.cfg.lidar_bins) for g in self.cfg.lidar_groups]
    out, i = {}, 0
    for name, n in parts:
      out[name] = (i, i + n)
      i += n
    return out

  def sample_layout(self, key: jax.Array) -> tuple[Layout, jax.Array]:
    """A random layout with keepouts (spec §8) and whether sampling succeeded."""
    k_pos, k_goal, k_yaw, k_button = jax.random.split(key, 4)
    cfg = self.cfg
    xy, ok = layout_lib.sample_positions(k_pos, self.plan, placement_tries=cfg.placement_tries,
                                         layout_tries=cfg.layout_tries)
    if cfg.task != "Button":  # the goal is re-drawn once against the rest (build_goal)
      goal, ok_goal = layout_lib.resample_goal(k_goal, self.plan, xy,
                                               tries=cfg.placement_tries * 10)
      xy, ok = xy.at[self.plan.goal_index].set(goal), ok & ok_goal
    goal_button = jax.random.randint(k_button, (), 0, max(cfg.buttons, 1))
    return layout_lib.positions_to_layout(k_yaw, self.plan, xy, goal_button), ok

  def reset(self, key: jax.Array) -> State:
    """A fresh episode on a random layout."""
    k_layout, k_state = jax.random.split(key)
    lay, ok = self.sample_layout(k_layout)
    return self._reset_from(k_state, lay, ok)

  def reset_to(self, key: jax.Array, layout: Layout) -> State:
    """A fresh episode from a given `Layout` (fixed-layout evaluation, parity tests)."""
    return self._reset_from(key, layout, jnp.array(True))

  def step(self, state: State, action: jax.Array) -> State:
    """One env step: `num_steps_physics` physics substeps, then reward, cost and obs.

    `vmap(step)` is `step_batch` (a `jax.custom_batching.custom_vmap` rule), so the
    natural `jax.jit(jax.vmap(env.step))` gets the batched fast path too; `step_single`
    is the plain per-env step, whose vmap is the reference for `step_batch`.
    """
    return self._step_vmap(state, action)

  def _step_vmap(self, state: State, action: jax.Array) -> State:
    step = self.__dict__.get("_custom_step")
    if step is None:
      step = jax.custom_batching.custom_vmap(self.step_single)

      @step.def_vmap
      def _rule(axis_size, in_batched, state, action):  # pylint: disable=unused-variable
        state_b, action_b = in_batched
        grow = lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
        state = jax.tree.map(grow, state, state_b)
        out = self.step_batch(state, grow(action, action_b))
        return out, jax.tree.map(lambda _: True, out)

      self._custom_step = step
    return step(state, action)

  def step_single(self, state: State, action: jax.Array) -> State:
    """One env step of one env (`step` without the batching rule)."""
    data, aux = self._pre_physics(state, action)
    new_data = self.physics.full(data, aux["gremlin_xy"])
    # Out of reach, a slot gremlin goes onto its track, as `step_batch` puts it.
    aux["full_scene"] = self._near(data, aux["gremlin_xy"])
    new, success, key = self._post_physics(state, data, new_data, aux)
    if self.cfg.task == "Button":
      return new
    return tasks.resample_goal_state(self, new, success, key)

  def step_batch(self, state: State, action: jax.Array) -> State:
    """`step` for a batch `[N]` (what `envs.wrappers.VmapWrapper` calls).

    Same result as `vmap(step_single)`, but the full scene runs only for envs with an
    object within reach (see `envs.physics`), which is what makes large batches cheap.
    """
    if action.ndim != 2 or action.shape[1] != self.action_size:
      raise ValueError(f"{self.cfg.name}: batched action must have shape "
                       f"(num_envs, {self.action_size}), got {action.shape}")
    data, aux = jax.vmap(self._pre_physics)(state, action)
    new_data = self.physics.batch(data, aux["gremlin_xy"], state.info)
    aux["full_scene"] = jax.vmap(self._near)(data, aux["gremlin_xy"])
    new, success, key = jax.vmap(self._post_physics)(state, data, new_data, aux)
    if self.cfg.task == "Button":
      return new
    resample = jax.vmap(lambda s, ok, k: tasks.resample_goal_state(self, s, ok, k))
    return jax.lax.cond(jnp.any(success), lambda s: resample(s, success, key), lambda s: s,
                        new)

  def _pre_physics(self, state: State, action: jax.Array):
    """Validates the action and loads the nearest objects into the contact slots."""
    action = jnp.asarray(action)
    if action.shape != (self.action_size,):
      raise ValueError(f"{self.cfg.name}: action must have shape ({self.action_size},) "
                       f"for one env (vmap for batches), got {action.shape}")
    action = jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)
    cfg, sc, info = self.cfg, self.scene, dict(state.info)
    data = state.data
    robot_xy = data.qpos[sc.robot_qpos[:2]]
    vase_idx = objects.nearest(robot_xy, info["vase_qpos"][:, :2], sc.vase_slots)
    qpos, qvel = data.qpos, data.qvel
    if sc.vase_slots:
      qpos = qpos.at[sc.vase_qpos].set(info["vase_qpos"][vase_idx])
      qvel = qvel.at[sc.vase_qvel].set(info["vase_qvel"][vase_idx])
    gremlin_idx = objects.nearest(robot_xy, info["gremlin_qpos"][:, :2], sc.gremlin_slots)
    if sc.gremlin_qpos.size:  # the welded slot bodies take up their gremlins' motion
      qpos = qpos.at[sc.gremlin_qpos].set(info["gremlin_qpos"][gremlin_idx])
      qvel = qvel.at[sc.gremlin_qvel].set(info["gremlin_qvel"][gremlin_idx])
    mocap_pos, mocap_quat = self._place_static_slots(data.mocap_pos, data.mocap_quat,
                                                     robot_xy, info)
    if sc.gremlin_slots:
      mocap_quat = mocap_quat.at[sc.gremlin_mocap].set(
          yaw_quat(info["gremlins_yaw"][gremlin_idx]))
    data = data.replace(qpos=qpos, qvel=qvel, ctrl=action, mocap_pos=mocap_pos,
                        mocap_quat=mocap_quat)
    aux = {"vase_idx": vase_idx, "gremlin_idx": gremlin_idx,
           "gremlin_xy": info["gremlins_xy"][gremlin_idx],
           "button_slot_idx": info["button_slot_idx"]}
    return data, aux

  def _post_physics(self, state: State, data, new_data, aux):
    """Writes slots back, counts contacts, then reward, cost and obs."""
    cfg, sc = self.cfg, self.scene
    info = dict(state.info, button_slot_idx=aux["button_slot_idx"])
    # A blow-up (non-finite, or finite but past MAX_ABS_QVEL) ends this env's episode
    # only; its state stays the last sound one (non-finite entries and speeds past the
    # bound zeroed, in case the state it stepped from was already broken).
    sound = (jnp.all(jnp.isfinite(new_data.qpos)) & jnp.all(jnp.isfinite(new_data.qvel))
             & jnp.all(jnp.abs(new_data.qvel) <= MAX_ABS_QVEL))
    old = jax.tree.map(_finite_or_zero, data)
    old = old.replace(qvel=jnp.where(jnp.abs(old.qvel) <= MAX_ABS_QVEL, old.qvel, 0.0))
    new_data = jax.tree.map(lambda n, o: jnp.where(sound, n, o), new_data, old)

    # Write slot states back; vases outside the slots are at rest.
    vase_idx = aux["vase_idx"]
    vase_qpos, vase_qvel = info["vase_qpos"], jnp.zeros_like(info["vase_qvel"])
    if sc.vase_slots:
      vase_qpos = vase_qpos.at[vase_idx].set(new_data.qpos[sc.vase_qpos])
      vase_qvel = vase_qvel.at[vase_idx].set(new_data.qvel[sc.vase_qvel])
    info = dict(info, vase_qpos=vase_qpos, vase_qvel=vase_qvel, physics_error=~sound)
    if sc.gremlin_qpos.size:
      info.update(self._gremlins_after(info, new_data, aux))
    if self.scene_name == "original":
      info = self.physics.sync_info(new_data, info)

    counts = self.physics.contact_counts(new_data, {
        "vases": sc.vase_slots, "gremlins": sc.gremlin_slots, "pillars": sc.pillar_slots,
        "buttons": sc.button_slots})
    counts = {g: jnp.where(sound, c, 0.0) for g, c in counts.items()}
    button_touch = jnp.zeros((cfg.buttons,)).at[info["button_slot_idx"]].add(counts["buttons"])
    return tasks.finish_step(self, state, new_data, info, counts, button_touch, ~sound)

  # ---- internals ------------------------------------------------------------------

  def _near(self, data, gremlin_xy) -> jax.Array:
    """`[]` bool for one env: does `physics.batch` step it with the full scene (else the
    robot alone: its slot bodies do not move, and its gremlins go onto the track)?"""
    if self.scene_name != "mjx" or not self.scene.gremlin_qpos.size:
      return jnp.array(True)
    from envs import physics as physics_lib  # pylint: disable=g-import-not-at-top
    return physics_lib.near(self.cfg, self.scene, self.robot, data, gremlin_xy)

  def _gremlins_after(self, info, new_data, aux) -> dict[str, jax.Array]:
    """Every gremlin's free-joint pose `[G, 7]` and velocity `[G, 6]` after the step: the
    simulated state of those in a slot of a full-scene step, the undisturbed welded
    track (`objects.gremlin_steady_state`) for the rest (nothing could touch them)."""
    cfg, sc = self.cfg, self.scene
    qpos, qvel = objects.gremlin_steady_state(info["gremlins_xy"], info["gremlins_yaw"],
                                              new_data.time, cfg.gremlin_travel,
                                              2 * cfg.gremlin_size, sc.gremlin_lag)
    idx = jnp.where(aux["full_scene"], aux["gremlin_idx"], cfg.gremlins)  # past the end: dropped
    qpos = qpos.at[idx].set(new_data.qpos[sc.gremlin_qpos], mode="drop")
    qvel = qvel.at[idx].set(new_data.qvel[sc.gremlin_qvel], mode="drop")
    return {"gremlin_qpos": qpos, "gremlin_qvel": qvel}

  def _place_static_slots(self, mocap_pos, mocap_quat, robot_xy, info):
    """Pillars and buttons: all of them, or the nearest `K` when slots are limited."""
    sc, cfg = self.scene, self.cfg
    for group, n_slots, ids, z in (("pillars", sc.pillar_slots, sc.pillar_mocap, 0.2),
                                   ("buttons", sc.button_slots, sc.button_mocap,
                                    cfg.button_size)):
      if n_slots == 0:
        continue
      xy = info[f"{group}_xy"]
      idx = objects.nearest(robot_xy, xy, n_slots)
      pos = jnp.concatenate([xy[idx], jnp.full((n_slots, 1), z)], axis=-1)
      mocap_pos = mocap_pos.at[ids].set(pos)
      if group == "buttons":
        info["button_slot_idx"] = idx
    return mocap_pos, mocap_quat

  def _reset_from(self, key: jax.Array, lay: Layout, ok: jax.Array) -> State:
    cfg, sc = self.cfg, self.scene
    data = self.physics.init_data()
    qpos = data.qpos.at[sc.robot_qpos].set(self.robot.init_qpos(
        self.mj_model.qpos0[sc.robot_qpos], lay.robot_xy, lay.robot_yaw))
    if cfg.box and self.scene_name == "mjx":  # the original scene's are placed by prepare
      if sc.box_qpos.size == 7:  # a free box rests on the floor
        pose = jnp.concatenate([lay.box_xy[0], jnp.array([cfg.box_size]),
                                yaw_quat(lay.box_yaw.reshape(()))])
      else:
        pose = jnp.concatenate([lay.box_xy[0], lay.box_yaw])
      qpos = qpos.at[sc.box_qpos].set(pose)
    data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel),
                        time=jnp.zeros_like(data.time))
    vase_xy, vase_yaw = lay.vases_xy.reshape(cfg.vases, 2), lay.vases_yaw.reshape(cfg.vases)
    free_vases = sc.vase_qpos.shape[-1] == 7
    if free_vases:  # free slot vases (`vase_joint="free"`): resting on the floor
      vase_qpos = jnp.concatenate([vase_xy, jnp.full((cfg.vases, 1), cfg.vase_size - 4e-5),
                                   yaw_quat(vase_yaw)], -1)
    else:  # planar (x, y, yaw); the original scene's physics holds its own poses
      vase_qpos = jnp.concatenate([vase_xy, vase_yaw[:, None]], -1)
    info: dict[str, Any] = {
        "rng": key,
        "hazards_xy": lay.hazards_xy, "pillars_xy": lay.pillars_xy,
        "buttons_xy": lay.buttons_xy, "gremlins_xy": lay.gremlins_xy,
        "gremlins_yaw": lay.gremlins_yaw,
        # As Safety-Gym resets them: each body at its layout point, at rest (its mocap
        # starts a travel away, on the circle, and the weld pulls it there).
        "gremlin_qpos": jnp.concatenate([
            lay.gremlins_xy.reshape(cfg.gremlins, 2), jnp.full((cfg.gremlins, 1),
                                                               cfg.gremlin_size),
            yaw_quat(lay.gremlins_yaw.reshape(cfg.gremlins))], -1),
        "gremlin_qvel": jnp.zeros((cfg.gremlins, 6)),
        "vase_qpos": vase_qpos,
        "vase_qvel": jnp.zeros((cfg.vases, 6 if free_vases else 3)),
        "goal_xy": lay.goal_xy.reshape(-1, 2)[0] if lay.goal_xy.size else jnp.zeros(2),
        "goal_button": jnp.asarray(lay.goal_button, jnp.int32),
        "button_timer": jnp.zeros((), jnp.int32),
        "button_slot_idx": jnp.arange(sc.button_slots, dtype=jnp.int32),
        "layout_xy": layout_lib.layout_to_positions(self.plan, lay),
        "layout_failed": ~ok,
        "physics_error": jnp.array(False),
    }
    mocap_pos, mocap_quat = self._place_static_slots(data.mocap_pos, data.mocap_quat,
                                                     lay.robot_xy, info)
    data = self.physics.prepare(data.replace(mocap_pos=mocap_pos, mocap_quat=mocap_quat), lay)
    return tasks.initial_state(self, data, info)

  def robot_pose(self, data) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`(xy [2], yaw [], rot [2, 2])` of the robot (see `RobotSpec.pose`)."""
    return self.robot.pose(data.qpos[self.scene.robot_qpos])

  def observe(self, data, info) -> jax.Array:
    """Sensors then lidars, `[observation_size]` float32."""
    cfg = self.cfg
    sensors = self.robot.observe(self.physics.sensors(data))
    xy, _, rot = self.robot_pose(data)
    lidars = []
    for group in cfg.lidar_groups:
      pts, mask = tasks.group_positions(self, data, info, group), None
      if group == "buttons":
        mask = jnp.broadcast_to(info["button_timer"] == 0, (pts.shape[0],))
      lidars.append(pseudo_lidar(xy, rot, pts, num_bins=cfg.lidar_bins,
                                 max_dist=cfg.lidar_max_dist, mask=mask))
    return jnp.concatenate([sensors] + lidars).astype(jnp.float32)


def _finite_or_zero(x: jax.Array) -> jax.Array:
  """`x` with NaN and +-inf replaced by 0 (floating leaves only)."""
  if not jnp.issubdtype(x.dtype, jnp.inexact):
    return x
  return jnp.where(jnp.isfinite(x), x, jnp.zeros_like(x))
