"""Safety-Gym's Point robot (spec §1): planar slide x, slide y, hinge z.

Bodies, joints, damping, actuator gears and force limits are Safety-Gym's. One change,
measured to make no difference (docs/deviations.md): the robot sphere does not collide
with the floor. With no z degree of freedom that contact never moves the robot; C
MuJoCo gives identical trajectories with and without it.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# MJCF pieces; `{name}` placeholders are filled by envs.scene.
DEFAULTS = """
    <motor ctrlrange="-1 1" ctrllimited="true" forcerange="-.05 .05" forcelimited="true"/>
    <velocity ctrlrange="-1 1" ctrllimited="true" forcerange="-.05 .05" forcelimited="true"/>
"""

BODY = """
    <body name="robot" pos="0 0 .1">
      <joint type="slide" axis="1 0 0" name="x" damping="0.01"/>
      <joint type="slide" axis="0 1 0" name="y" damping="0.01"/>
      <joint type="hinge" axis="0 0 1" name="z" damping="0.005"/>
      <geom name="robot" type="sphere" size=".1" friction="1 0.01 0.01"/>
      <geom name="pointarrow" pos="0.1 0 0" size="0.05 0.05 0.05" type="box"/>
      <site name="robot" size="0.032" type="sphere"/>
    </body>
"""

ACTUATORS = """
    <motor gear="0.3 0 0 0 0 0" site="robot" name="x"/>
    <velocity gear="0.3" joint="z" kv="1" name="z"/>
"""

# The reference model as Safety-Gym writes it (floor contact included), for parity tests.
REFERENCE_SENSORS = """
    <accelerometer site="robot" name="accelerometer"/>
    <velocimeter site="robot" name="velocimeter"/>
    <gyro site="robot" name="gyro"/>
    <magnetometer site="robot" name="magnetometer"/>
"""


@dataclasses.dataclass(frozen=True)
class RobotSpec:
  """Static description of a robot."""

  name: str
  timestep: float
  action_size: int
  collision_geoms: tuple[str, ...]  # robot geoms that touch objects
  sensor_size: int
  defaults: str
  body: str
  actuators: str


POINT = RobotSpec(name="Point", timestep=0.002, action_size=2,
                  collision_geoms=("robot", "pointarrow"), sensor_size=12,
                  defaults=DEFAULTS, body=BODY, actuators=ACTUATORS)

MAGNETIC_FIELD = jnp.array([0.0, -0.5, 0.0])
GRAVITY_Z = 9.81


def point_pose(qpos: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """`(xy [2], yaw [], rot [2, 2] world-from-body)` from the robot's `qpos[:3]`."""
  yaw = qpos[2]
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  rot = jnp.array([[c, -s], [s, c]])
  return qpos[:2], yaw, rot


def point_sensors(qpos: jax.Array, qvel: jax.Array, qacc: jax.Array) -> jax.Array:
  """accelerometer(3), velocimeter(3), gyro(3), magnetometer(3): `[12]`, site frame.

  The site sits at the body origin on the yaw axis, so the site's classical linear
  acceleration is `(qacc_x, qacc_y, 0)` and MuJoCo's accelerometer adds `-gravity`.
  The env passes the final state's `point_free_qacc`, as Safety-Gym reads sensors after
  a final `mj_forward`.
  """
  _, _, rot2 = point_pose(qpos)
  rot = jnp.eye(3).at[:2, :2].set(rot2)
  acc = rot.T @ jnp.array([qacc[0], qacc[1], GRAVITY_Z])
  vel = rot.T @ jnp.array([qvel[0], qvel[1], 0.0])
  gyro = jnp.array([0.0, 0.0, qvel[2]])
  mag = rot.T @ MAGNETIC_FIELD
  return jnp.concatenate([acc, vel, gyro, mag]).astype(jnp.float32)


@functools.cache
def _point_inertia() -> tuple[float, tuple[float, float], float]:
  """`(mass, com [2] in the body frame, inertia about the yaw axis at the origin)`."""
  m = mujoco.MjModel.from_xml_string(
      f'<mujoco><default><geom density="1"/></default><worldbody>{BODY}</worldbody></mujoco>')
  b = m.body("robot").id
  rot = np.zeros(9)
  mujoco.mju_quat2Mat(rot, m.body_iquat[b])
  rot = rot.reshape(3, 3)
  i_zz = (rot @ np.diag(m.body_inertia[b]) @ rot.T)[2, 2]
  com, mass = m.body_ipos[b][:2], float(m.body_mass[b])
  return mass, (float(com[0]), float(com[1])), float(i_zz + mass * com @ com)


def point_free_qacc(qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array) -> jax.Array:
  """`[3]` qacc of the robot alone (no contacts) at `(qpos, qvel)` under `ctrl`.

  What C MuJoCo's `mj_forward` gives the free Point robot: `M(q) qacc = tau - bias`, with
  the off-axis arrow mass coupling yaw and translation. Safety-Gym reads the accelerometer
  after a final `mj_forward`; the last substep's qacc is half a yaw-servo chatter period
  off (the servo is unstable under Euler at 0.002 s and flips between its force limits
  every substep), which swings the lateral reading by ~10 m/s^2 (docs/deviations.md).
  Contact forces at the final state are left out (C MuJoCo would include them).
  """
  mass, (cx, cy), i_o = _point_inertia()
  yaw, w = qpos[2], qvel[2]
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  d = jnp.array([-s * cx - c * cy, c * cx - s * cy])  # d(R com)/d yaw
  rc = jnp.array([c * cx - s * cy, s * cx + c * cy])  # R com
  m = jnp.array([[mass, 0.0, mass * d[0]], [0.0, mass, mass * d[1]],
                 [mass * d[0], mass * d[1], i_o]])
  fwd = 0.3 * jnp.clip(ctrl[0], -0.05, 0.05)  # motor: force limit, then gear
  turn = 0.3 * jnp.clip(ctrl[1] - 0.3 * w, -0.05, 0.05)  # velocity servo, kv 1
  tau = jnp.array([fwd * c + mass * w * w * rc[0], fwd * s + mass * w * w * rc[1], turn])
  tau = tau - jnp.array([0.01, 0.01, 0.005]) * qvel[:3]  # joint damping
  return jnp.linalg.solve(m, tau)
