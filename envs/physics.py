"""Physics of one env step, and the batched active-set step that makes it cheap.

An env step is `num_steps_physics` MJX substeps of the scene (robot plus contact
slots). Most of the time no object is within reach of the robot and every slot object
is at rest; then the objects feel no force at all, and the robot moves exactly as it
would alone. `Physics.step_batch` uses this: it steps every env with a robot-only model
(no contacts, no constraint solver: ~20x cheaper), then re-runs the full scene only for
the envs that need it ("near": an object within reach during this step, or a slot
object still moving), in fixed-size chunks inside a `lax.while_loop`, so the full
scene is compiled once and its cost scales with the number of near envs. The result
equals stepping every env with the full scene (`tests/test_physics.py`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
import mujoco

from envs import chunked, objects, scene as scene_lib
from envs.registry import TaskConfig
from envs.robots import ROBOTS
from envs.scene import Scene, build_xml

MOVING = 1e-6  # slot speeds below this count as at rest


class Physics:
  """Full-scene and robot-only MJX models of one task, and their step functions.

  The robot-only model (robot and floor, with the robot's sensors) also gives the
  sensor readings: `sensors` runs one `mjx.forward` of it at the final state, as
  Safety-Gym reads sensors after a final `mj_forward` (contact forces from objects are
  left out there; docs/deviations.md).
  """

  @property
  def vase_speed_dims(self) -> int:
    return scene_lib.vase_speed_dims(self.scene)

  def __init__(self, cfg: TaskConfig, scene: Scene, mjx_model):
    self.cfg, self.scene, self.mx = cfg, scene, mjx_model
    self.robot = ROBOTS[cfg.robot]
    light_cfg = dataclasses.replace(cfg, vases=0, gremlins=0, pillars=0, buttons=0, box=False)
    self.light_mj = mujoco.MjModel.from_xml_string(build_xml(light_cfg, sensors=True))
    self.light_mx = mjx.put_model(self.light_mj, impl="jax")
    self._light0 = mjx.make_data(self.light_mx, impl="jax")
    self._data0 = mjx.make_data(mjx_model, impl="jax")
    self.nq_robot = self.light_mj.nq
    self.nv_robot = self.light_mj.nv
    if not np.array_equal(scene.robot_qpos, np.arange(self.nq_robot)):
      raise AssertionError("the robot must own the first qpos entries of the scene")

  # ---- one env ----------------------------------------------------------------------

  def init_data(self):
    """The scene's reference `mjx.Data` (what a reset starts from)."""
    return self._data0

  def prepare(self, data, lay=None):
    """A fresh state as the env reads it (MJX: nothing to do; sensors are on demand)."""
    del lay
    return data

  def contact_counts(self, data, slots: dict[str, int]) -> dict[str, jax.Array]:
    """Robot contacts with each slot of each group, from the last substep's collision."""
    dist = data._impl.contact.dist
    return {g: objects.contact_counts(dist, self.scene.contact_group, self.scene.contact_slot,
                                      g, n) for g, n in slots.items()}

  def full(self, data, gremlin_xy: jax.Array):
    """Full-scene substeps. `gremlin_xy: [Kg, 2]` layout points of the gremlin slots."""
    cfg, sc = self.cfg, self.scene

    def substep(d, _):
      if sc.gremlin_slots:  # gremlin mocaps move before every physics step
        g = objects.gremlin_positions(gremlin_xy, d.time, cfg.gremlin_travel)
        z = jnp.full((sc.gremlin_slots, 1), 2 * cfg.gremlin_size)
        d = d.replace(mocap_pos=d.mocap_pos.at[sc.gremlin_mocap].set(
            jnp.concatenate([g, z], axis=-1)))
      return mjx.step(self.mx, d), None

    out, _ = jax.lax.scan(substep, data, None, length=cfg.num_steps_physics)
    return out

  def light(self, data):
    """Robot-only substeps; objects stay where they are, at rest, with no contacts."""
    nq, nv = self.nq_robot, self.nv_robot
    d = self._light0.replace(qpos=data.qpos[:nq], qvel=data.qvel[:nv], ctrl=data.ctrl,
                             time=data.time, qacc_warmstart=data.qacc_warmstart[:nv])
    d, _ = jax.lax.scan(lambda x, _: (mjx.step(self.light_mx, x), None), d, None,
                        length=self.cfg.num_steps_physics)
    contact = data._impl.contact
    out = data.replace(qpos=data.qpos.at[:nq].set(d.qpos),
                       qvel=jnp.zeros_like(data.qvel).at[:nv].set(d.qvel),
                       qacc=jnp.zeros_like(data.qacc).at[:nv].set(d.qacc),
                       qacc_warmstart=data.qacc_warmstart.at[:nv].set(d.qacc_warmstart),
                       time=d.time)
    return out.tree_replace({"_impl.contact": contact.replace(
        dist=jnp.ones_like(contact.dist))})

  def sensors(self, data) -> jax.Array:
    """`[nsensordata]` robot sensors at the state `data` (full scene), final-forward style."""
    nq, nv = self.nq_robot, self.nv_robot
    d = self._light0.replace(qpos=data.qpos[:nq], qvel=data.qvel[:nv], ctrl=data.ctrl,
                             time=data.time, qacc_warmstart=data.qacc_warmstart[:nv])
    d = mjx.forward(self.light_mx, d)
    if d._impl.efc_J.size == 0:
      # mjx.forward returns before the acceleration sensors when the model has no
      # constraint rows (Point: no contacts at all); C MuJoCo computes them regardless.
      d = mjx.sensor_acc(self.light_mx, d)
    return d.sensordata

  def near(self, data, gremlin_xy: jax.Array, info) -> jax.Array:
    """`[]` bool: could any object touch the robot, or move, during this step?"""
    del info
    return near(self.cfg, self.scene, self.robot, data, gremlin_xy)

  # ---- a batch ----------------------------------------------------------------------

  def batch(self, data, gremlin_xy: jax.Array, info):
    """`[N]` env steps: the active-set `step_batch` with `near` of every env."""
    need = jax.vmap(self.near)(data, gremlin_xy, info)
    return self.step_batch(data, gremlin_xy, need)

  def step_batch(self, data, gremlin_xy: jax.Array, need: jax.Array, *,
                 chunk: int | None = None):
    """Steps `[N]` envs: robot-only for all, then the full scene for `need` envs.

    Args:
      data: batched `mjx.Data` `[N]`, slots loaded and `ctrl` set.
      gremlin_xy: `[N, Kg, 2]`.
      need: `[N]` bool from `near`.
      chunk: envs per full-scene call (default `ceil(N / 32)`, measured best at N=512).
    """
    m = int(chunk or chunked.chunk_size(need.shape[0], 32))
    full = lambda d_g: jax.vmap(self.full)(*d_g)
    return chunked.update_rows(need, full, (data, gremlin_xy), jax.vmap(self.light)(data), m)


def near(cfg: TaskConfig, sc: Scene, robot, data, gremlin_xy: jax.Array) -> jax.Array:
  """`[]` bool: could any slot object touch the robot, or move, during this env step?

  `data` is the state about to be stepped (`mjx.Data` or the C backend's `CData`:
  only `qpos`, `qvel`, `mocap_pos` and `time` are read).
  """
  robot_xy = data.qpos[:2]
  need = jnp.array(False)

  def close(xy, radius):
    d = jnp.linalg.norm(xy - robot_xy, axis=-1)
    return jnp.any(d < robot.radius + radius + robot.reach_margin)

  if sc.vase_slots:
    need |= close(data.qpos[sc.vase_qpos[:, :2]], cfg.vase_size * np.sqrt(2))
    need |= jnp.any(jnp.abs(data.qvel[sc.vase_qvel]) > MOVING)
  if sc.gremlin_slots:  # the slot bodies (their mocaps move ~travel * dt per step)
    g = (data.qpos[sc.gremlin_qpos[:, :2]] if sc.gremlin_qpos.size
         else objects.gremlin_positions(gremlin_xy, data.time, cfg.gremlin_travel))
    need |= close(g, cfg.gremlin_size * np.sqrt(2) + cfg.gremlin_travel * 0.05)
  if sc.pillar_slots:
    need |= close(data.mocap_pos[sc.pillar_mocap][:, :2], cfg.pillar_size)
  if sc.button_slots:
    need |= close(data.mocap_pos[sc.button_mocap][:, :2], cfg.button_size)
  if cfg.box:
    need |= close(data.qpos[sc.box_qpos[:2]][None], 1.5 * cfg.box_size * np.sqrt(2))
    need |= jnp.any(jnp.abs(data.qvel[sc.box_qvel]) > MOVING)
  return need
