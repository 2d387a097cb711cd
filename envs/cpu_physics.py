"""The C-MuJoCo physics backend: one host call per batched env step, into `mujoco.rollout`.

`CPhysics` has the interface of `envs.physics.Physics` (what `SafetyEnv` calls), but
steps the scene in C MuJoCo on a persistent thread pool that uses every core, from
inside jit through `jax.pure_callback` (`vmap_method="broadcast_all"`): however many
`vmap`s (envs, seeds) wrap `env.step`, the jitted program makes one host call per env
step with every env in it, and C steps them in parallel. No XLA compile of the solver.

The physics state lives in the env state as `CData` arrays: the float32 `qpos`, `qvel`,
`time`, `ctrl`, mocaps the task code reads and writes (as with `mjx.Data`), and
`exact`, the float64 state C left after the last step (stored as uint32 bit pairs,
since jax runs float32). The host takes each float64 entry whose float32 rounding still
equals the float32 entry, and the float32 entry where the task code changed it (a reset,
a contact slot loaded with another object), so C steps its own float64 trajectory and
the float32 copies cost no precision.

One env step is `num_steps_physics + 1` calls of `mj_step` in one `rollout`: the
first `num_steps_physics` are the substeps (gremlin mocaps moved before each, in
float64 from the float64 time, as in Safety-Gym's `Engine.step`); the state after the
last substep is the new state, and the extra step's `sensordata` -- computed by its
`mj_forward` before it integrates -- is Safety-Gym's final `mj_forward`: the robot's
sensors and the robot-object contact counts (MJCF `contact` sensors, `data="found"`)
at the new state. Its integration is thrown away.

`rollout` gives no warm start back, so the next step's warm start is the last
substep's velocity change over `dt` (its `qacc` up to the Euler integrator's implicit
damping). The solver runs to convergence (MuJoCo's default caps, also on the MJX
scene), so that start changes the state by ~1e-12 (with the MJX scene's 4-iteration
cap it would move the Car by 0.1 m in 50 steps; docs/deviations.md). A MuJoCo warning (instability, NaN) stops that env's rollout (MuJoCo resets
its data); the env gets NaN in `qpos`, which `SafetyEnv` turns into a physics error
that ends only that env's episode, as on the MJX backend.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.cpu_state import FULL_STATE, CData, CModel, Pool, contact_sensors_xml, num_threads, state_offsets
from envs.registry import TaskConfig
from envs.robots import ROBOTS

BACKENDS = ("mjx", "mujoco")
C_SOLVER_ITERATIONS = (100, 50)  # MuJoCo's default Newton iterations, line-search steps
SCENES = ("mjx", "original")
class CPhysics:
  """C-MuJoCo stepping of one task's scene (see the module docstring).

  Interface of `envs.physics.Physics` for `SafetyEnv`: `init_data`, `prepare` (sensors
  of a fresh state), `full` (one env step), `batch` (a batch of env steps), `sensors`,
  `contact_counts`.
  """

  @property
  def vase_speed_dims(self) -> int:  # of the project's scene (the original's: 3)
    from envs import scene as scene_lib  # pylint: disable=g-import-not-at-top
    return scene_lib.vase_speed_dims(self.scene)

  def __init__(self, cfg: TaskConfig, cmodel: CModel, nthread: int | None = None,
               light_xml: str | None = None):
    self.cfg, self.cm = cfg, cmodel
    self.robot = ROBOTS[cfg.robot]
    m = self.model = cmodel.model
    self.nstate = mujoco.mj_stateSize(m, FULL_STATE)
    self._off = state_offsets(m)
    self.nsub = cfg.num_steps_physics
    self.dt = float(m.opt.timestep)
    self.pool = Pool(m, num_threads() if nthread is None else nthread)
    self._contact_rows = {}
    for i, (g, k) in enumerate(cmodel.contacts):
      self._contact_rows.setdefault(g, []).append((cmodel.model.nsensordata
                                                   - len(cmodel.contacts) + i, k))
    self._cdata0 = self._initial()
    self.light = None
    if light_xml is not None:
      lm = self.light = mujoco.MjModel.from_xml_string(light_xml)
      self.light_pool = Pool(lm, self.pool.nthread)
      self._light_off = state_offsets(lm)
      if mujoco.mj_stateSize(lm, FULL_STATE) != 1 + lm.nq + lm.nv + lm.na or lm.na != m.na:
        raise AssertionError("robot-only state must be time, qpos, qvel, act")
      # columns of the full scene's state that the robot-only state holds, in its order
      self._light_cols = np.concatenate([
          [self._off["time"]], self._off["qpos"] + np.arange(lm.nq),
          self._off["qvel"] + np.arange(lm.nv), self._off["act"] + np.arange(m.na)]).astype(int)

  # ---- state --------------------------------------------------------------------------

  def _initial(self) -> CData:
    m = self.model
    d = mujoco.MjData(m)
    f32 = lambda x: jnp.asarray(np.asarray(x, np.float64), jnp.float32)
    return CData(qpos=f32(m.qpos0), qvel=f32(np.zeros(m.nv)), act=f32(np.zeros(m.na)),
                 ctrl=f32(np.zeros(m.nu)), mocap_pos=f32(d.mocap_pos.reshape(m.nmocap, 3)),
                 mocap_quat=f32(d.mocap_quat.reshape(m.nmocap, 4)), time=f32(0.0),
                 qacc_warmstart=f32(np.zeros(m.nv)),
                 exact=jnp.zeros((self.nstate, 2), jnp.uint32),
                 sensordata=f32(np.zeros(m.nsensordata)))

  def init_data(self) -> CData:
    """The model's reference state (`qpos0`, at rest, mocaps where the MJCF puts them)."""
    return self._cdata0

  def sensors(self, data: CData) -> jax.Array:
    """`[robot nsensordata]` robot sensors at `data` (from the last host call)."""
    return data.sensordata[:self.cm.robot_sensors]

  def contact_counts(self, data: CData, slots: dict[str, int]) -> dict[str, jax.Array]:
    """Robot contacts with each slot of each group at `data`: group -> `[slots]`."""
    out = {}
    for g, n in slots.items():
      rows = self._contact_rows.get(g, [])
      n = max(n, len(rows))  # the original scene has a sensor per object, no slots
      c = jnp.zeros((n,), jnp.float32)
      for row, k in rows:
        c = c.at[k].set(data.sensordata[row])
      out[g] = c
    return out

  # ---- host calls ---------------------------------------------------------------------

  def prepare(self, data: CData, lay=None) -> CData:
    """`data` with `sensordata` of its own state (a fresh state after a reset).

    Free bodies of the scene (`free_bodies`) are put at `lay` on the host, in float64 as
    MuJoCo's compiler would place them (`mju_normalize4` of the yaw quaternion).
    """
    place = self.free_layout(lay) if lay is not None else jnp.zeros((0, 3))
    return self._call(data, jnp.zeros((self.cm.gremlin_mocap.size, 2)), forward=True,
                      place=place)

  free_qpos = np.zeros((0,), np.int32)  # qpos address of each free body the reset places
  free_z = np.zeros((0,))  # and its height

  def free_layout(self, lay) -> jax.Array:
    """`[F, 3]` layout `(x, y, yaw)` of each free body (none in the MJX scene)."""
    del lay
    return jnp.zeros((0, 3), jnp.float32)

  def full(self, data: CData, gremlin_xy: jax.Array) -> CData:
    """One env step of one env (vmap it freely: it stays one host call)."""
    return self._call(data, gremlin_xy, forward=False)

  def batch(self, data: CData, gremlin_xy: jax.Array, info: Any) -> CData:
    """One env step of `[N]` envs in one host call.

    With a robot-only model (the MJX scene), envs with no object within reach and every
    slot object at rest (`envs.physics.near`) are stepped with it, the others with the
    full scene, as the MJX backend's active-set `step_batch` does; else `vmap(full)`.
    """
    del info
    if self.light is None:
      return jax.vmap(self.full)(data, gremlin_xy)
    from envs import physics as physics_lib  # pylint: disable=g-import-not-at-top
    need = jax.vmap(lambda d, g: physics_lib.near(self.cfg, self.scene, self.robot, d, g))(
        data, gremlin_xy)
    return jax.vmap(lambda d, g, k: self._call(d, g, forward=False, need=k))(
        data, gremlin_xy, need)

  def _call(self, data: CData, gremlin_xy: jax.Array, *, forward: bool,
            place: jax.Array | None = None, need: jax.Array | None = None) -> CData:
    m = self.model
    f32 = jax.ShapeDtypeStruct
    shapes = CData(qpos=f32((m.nq,), jnp.float32), qvel=f32((m.nv,), jnp.float32),
                   act=f32((m.na,), jnp.float32), ctrl=data.ctrl, mocap_pos=data.mocap_pos,
                   mocap_quat=data.mocap_quat, time=f32((), jnp.float32),
                   qacc_warmstart=f32((m.nv,), jnp.float32),
                   exact=f32((self.nstate, 2), jnp.uint32),
                   sensordata=f32((m.nsensordata,), jnp.float32))
    out_shape = (shapes.qpos, shapes.qvel, shapes.act, shapes.time, shapes.qacc_warmstart,
                 shapes.exact, shapes.sensordata)
    args = (data.qpos, data.qvel, data.act, data.time, data.qacc_warmstart, data.exact,
            data.ctrl, data.mocap_pos, data.mocap_quat, jnp.asarray(gremlin_xy, jnp.float32),
            jnp.zeros((0, 3), jnp.float32) if place is None else place)
    fn = self._host_forward if forward else self._host_step
    if need is not None:
      args, fn = args + (need,), self._host_step_active
    qpos, qvel, act, time, warm, exact, sens = jax.pure_callback(
        fn, out_shape, *args, vmap_method="broadcast_all")
    return data.replace(qpos=qpos, qvel=qvel, act=act, time=time, qacc_warmstart=warm,
                        exact=exact, sensordata=sens)

  def _host_inputs(self, qpos, qvel, act, time, warm, exact, ctrl, mocap_pos, mocap_quat,
                   gremlin_xy, place, *, forward: bool):
    """Flattens the batch, rebuilds the float64 state and the per-substep controls."""
    m, off = self.model, self._off
    batch = np.shape(time)
    n = int(np.prod(batch, dtype=np.int64))
    exact = np.ascontiguousarray(np.asarray(exact).reshape(n, self.nstate, 2)).view(
        np.float64).reshape(n, self.nstate)

    def merge(x32, lo, size):  # float64 where its float32 rounding is unchanged
      x32 = np.asarray(x32, np.float32).reshape(n, size)
      x64 = exact[:, lo:lo + size]
      return np.where(x64.astype(np.float32) == x32, x64, x32.astype(np.float64))

    state = exact.copy()
    state[:, off["time"]:off["time"] + 1] = merge(time, off["time"], 1)
    state[:, off["qpos"]:off["qpos"] + m.nq] = merge(qpos, off["qpos"], m.nq)
    state[:, off["qvel"]:off["qvel"] + m.nv] = merge(qvel, off["qvel"], m.nv)
    state[:, off["act"]:off["act"] + m.na] = merge(act, off["act"], m.na)
    control = np.concatenate([np.asarray(ctrl, np.float64).reshape(n, m.nu),
                              np.asarray(mocap_pos, np.float64).reshape(n, 3 * m.nmocap),
                              np.asarray(mocap_quat, np.float64).reshape(n, 4 * m.nmocap)],
                             axis=-1)
    if self.cm.static_mocap.size:
      control[:, m.nu + 3 * self.cm.static_mocap + 2] = self.cm.static_z
    control = np.repeat(control[:, None], self.nsub + 1, axis=1)
    kg = self.cm.gremlin_mocap.size
    if kg and not forward:
      # Gremlins circle their layout point: position at each substep's start time.
      t = state[:, :1] + self.dt * np.minimum(np.arange(self.nsub + 1), self.nsub - 1)
      gxy = np.asarray(gremlin_xy, np.float64).reshape(n, 1, kg, 2)
      travel = self.cfg.gremlin_travel
      pos = np.empty((n, self.nsub + 1, kg, 3))
      pos[..., 0] = gxy[..., 0] + travel * np.sin(t)[..., None]
      pos[..., 1] = gxy[..., 1] + travel * np.cos(t)[..., None]
      pos[..., 2] = self.cm.gremlin_z
      cols = m.nu + 3 * self.cm.gremlin_mocap[:, None] + np.arange(3)[None]
      control[:, :, cols.reshape(-1)] = pos.reshape(n, self.nsub + 1, 3 * kg)
    warm = np.asarray(warm, np.float64).reshape(n, m.nv)
    if forward and self.free_qpos.size:
      place = np.asarray(place, np.float64).reshape(n, self.free_qpos.size, 3)
      # cos, sin of the float32 half yaw in float32 (as jax and envs/reference.py do)
      half = np.asarray(place[..., 2], np.float32) / np.float32(2)
      quat = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)],
                      -1).astype(np.float64)
      norm = np.sqrt(quat[..., 0] * quat[..., 0] + quat[..., 1] * quat[..., 1]
                     + quat[..., 2] * quat[..., 2] + quat[..., 3] * quat[..., 3])
      quat = np.where((np.abs(norm - 1) > mujoco.mjMINVAL)[..., None], quat / norm[..., None],
                      quat)  # mju_normalize4, as the compiler normalises body quats
      z = np.broadcast_to(self.free_z, half.shape)
      q = np.concatenate([place[..., :2], z[..., None], quat], axis=-1)
      cols = off["qpos"] + self.free_qpos[:, None] + np.arange(7)[None]
      state[:, cols.reshape(-1)] = q.reshape(n, -1)
    return batch, n, state, control, warm

  def _host_outputs(self, batch, n, final, sens, ok):
    m, off = self.model, self._off
    f32 = lambda x, *shape: np.asarray(x, np.float32).reshape(batch + shape)
    qpos = final[:, off["qpos"]:off["qpos"] + m.nq].astype(np.float32)
    qpos[~ok] = np.nan  # a MuJoCo warning: a physics error for this env
    return (f32(qpos, m.nq), f32(final[:, off["qvel"]:off["qvel"] + m.nv], m.nv),
            f32(final[:, off["act"]:off["act"] + m.na], m.na), f32(final[:, off["time"]]),
            np.ascontiguousarray(final).view(np.uint32).reshape(batch + (self.nstate, 2)),
            f32(sens, m.nsensordata))

  def _host_step(self, *args):
    batch, n, state, control, warm = self._host_inputs(*args, forward=False)
    out, sens = self.pool.run(self.model, state, control, warm, self.nsub + 1)
    final = out[:, self.nsub - 1]
    off, nv = self._off, self.model.nv
    t_end = state[:, self._off["time"]] + self.nsub * self.dt
    ok = np.abs(final[:, off["time"]] - t_end) < 0.5 * self.dt
    prev = out[:, self.nsub - 2] if self.nsub > 1 else state
    qvel = slice(off["qvel"], off["qvel"] + nv)
    warm = (final[:, qvel] - prev[:, qvel]) / self.dt
    res = self._host_outputs(batch, n, final, sens[:, self.nsub], ok)
    return res[:4] + (np.asarray(warm, np.float32).reshape(batch + (nv,)),) + res[4:]

  def _host_step_active(self, *args):
    """`_host_step` with the robot-only model for the envs where `need` is False."""
    *args, need = args
    batch, n, state, control, warm = self._host_inputs(*args, forward=False)
    need = np.asarray(need, bool).reshape(n)
    m, off, nsub, lm = self.model, self._off, self.nsub, self.light
    final = state.copy()
    sens = np.zeros((n, m.nsensordata))
    new_warm = np.zeros((n, m.nv))
    ok = np.ones(n, bool)
    qvel = slice(off["qvel"], off["qvel"] + m.nv)
    t_end = state[:, off["time"]] + nsub * self.dt
    full = np.nonzero(need)[0]
    if full.size:
      out, s = self.pool.run(m, state[full], control[full], warm[full], nsub + 1)
      final[full] = out[:, nsub - 1]
      sens[full] = s[:, nsub]
      prev = out[:, nsub - 2] if nsub > 1 else state[full]
      new_warm[full] = (out[:, nsub - 1, qvel] - prev[:, qvel]) / self.dt
    light = np.nonzero(~need)[0]
    if light.size:
      cols = self._light_cols
      nu = m.nu
      out, s = self.light_pool.run(lm, state[light][:, cols], control[light, :, :nu],
                                   warm[light][:, :lm.nv], nsub + 1)
      lf = out[:, nsub - 1]
      rows = final[light]
      rows[:, cols] = lf
      rows[:, qvel.start + lm.nv:qvel.stop] = 0.0  # slot objects at rest
      final[light] = rows
      sens[light, :self.cm.robot_sensors] = s[:, nsub]
      prev = out[:, nsub - 2] if nsub > 1 else state[light][:, cols]
      lo = self._light_off["qvel"]
      new_warm[light, :lm.nv] = (lf[:, lo:lo + lm.nv] - prev[:, lo:lo + lm.nv]) / self.dt
    ok = np.abs(final[:, off["time"]] - t_end) < 0.5 * self.dt
    res = self._host_outputs(batch, n, final, sens, ok)
    return res[:4] + (np.asarray(new_warm, np.float32).reshape(batch + (m.nv,)),) + res[4:]

  def _host_forward(self, *args):
    batch, n, state, control, warm = self._host_inputs(*args, forward=True)
    _, sens = self.pool.run(self.model, state, control[:, :1], warm, 1)
    res = self._host_outputs(batch, n, state, sens[:, 0], np.ones(n, bool))
    return res[:4] + (np.asarray(warm, np.float32).reshape(batch + (self.model.nv,)),) + res[4:]


def mjx_scene_model(cfg: TaskConfig, scene) -> CModel:
  """The MJX scene (`envs/scene.py`: robot, contact slots, explicit pairs) for C MuJoCo,
  with the robot's sensors and one contact sensor per slot of each colliding group."""
  from envs import scene as scene_lib  # pylint: disable=g-import-not-at-top
  groups = [(g, k, f"{g[:-1]}{k}") for g, n in (
      ("vases", scene.vase_slots), ("gremlins", scene.gremlin_slots),
      ("pillars", scene.pillar_slots), ("buttons", scene.button_slots)) for k in range(n)]
  # C MuJoCo collides the Car's wheel cylinders with every object, so they touch objects
  # themselves, not MJX's box proxies (docs/deviations.md, row 16).
  xml = scene_lib.build_xml(cfg, sensors=True, exact=True)
  if "</sensor>" not in xml:
    raise AssertionError("the robot has no sensors")
  xml = xml.replace("</sensor>", contact_sensors_xml(groups) + "</sensor>")
  m = mujoco.MjModel.from_xml_string(xml)
  return CModel(model=m, robot_sensors=m.nsensordata - len(groups),
                contacts=tuple((g, k) for g, k, _ in groups),
                gremlin_mocap=np.asarray(scene.gremlin_mocap, np.int32),
                gremlin_z=2 * cfg.gremlin_size)


def make_physics(cfg: TaskConfig, scene, scene_name: str) -> CPhysics:
  """`CPhysics` of `cfg` on the scene `scene_name` (`"mjx"` or `"original"`)."""
  if scene_name == "mjx":
    from envs import scene as scene_lib  # pylint: disable=g-import-not-at-top
    light_cfg = dataclasses.replace(cfg, vases=0, gremlins=0, pillars=0, buttons=0, box=False)
    phys = CPhysics(cfg, mjx_scene_model(cfg, scene),
                    light_xml=scene_lib.build_xml(light_cfg, sensors=True))
    # The scene caps Newton at `solver_iterations` for MJX (under vmap the slowest env
    # sets the cost). C MuJoCo converges in a few iterations at about the same cost
    # (BENCHMARKS.md), and only a converged solve makes the approximate warm start
    # (module docstring) irrelevant, so C runs MuJoCo's defaults (100 / 50).
    for m in (phys.model, phys.light):
      m.opt.iterations, m.opt.ls_iterations = C_SOLVER_ITERATIONS
    phys.scene = scene
    return phys
  if scene_name == "original":
    from envs.original_scene import OriginalPhysics  # pylint: disable=g-import-not-at-top
    return OriginalPhysics(cfg)
  raise ValueError(f"unknown scene {scene_name!r}; choices: {', '.join(SCENES)}")


def default_backend() -> str:
  """`SGAWP_PHYSICS` if set, else `mujoco` when JAX's default device is a CPU, else `mjx`."""
  env = os.environ.get("SGAWP_PHYSICS", "").strip()
  if env:
    return check_choice("backend", env, BACKENDS)
  return "mujoco" if jax.default_backend() == "cpu" else "mjx"


def check_choice(what: str, value: str, choices: tuple[str, ...]) -> str:
  if value not in choices:
    raise ValueError(f"unknown {what} {value!r}; choices: {', '.join(choices)}")
  return value
