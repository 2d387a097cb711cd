"""Safety-Gym's Point robot (spec §1): planar slide x, slide y, hinge z.

Bodies, joints, damping, actuator gears and force limits are Safety-Gym's. One change,
measured to make no difference (docs/deviations.md): the robot sphere does not collide
with the floor. With no z degree of freedom that contact never moves the robot; C
MuJoCo gives identical trajectories with and without it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.robots.common import SITE_SENSORS, SITE_SENSORS_XML
from envs.robots.spec import RobotSpec

DEFAULTS = """
    <motor ctrlrange="-1 1" ctrllimited="true" forcerange="-.05 .05" forcelimited="true"/>
    <velocity ctrlrange="-1 1" ctrllimited="true" forcerange="-.05 .05" forcelimited="true"/>
    <site size="0.032" type="sphere"/>
"""

# Origin at the world origin: the slide joints' qpos is the robot's world XY.
BODY = """
    <body name="robot" pos="0 0 .1">
      <joint type="slide" axis="1 0 0" name="x" damping="0.01"/>
      <joint type="slide" axis="0 1 0" name="y" damping="0.01"/>
      <joint type="hinge" axis="0 0 1" name="z" damping="0.005"/>
      <geom name="robot" type="sphere" size=".1" friction="1 0.01 0.01"/>
      <geom name="pointarrow" pos="0.1 0 0" size="0.05 0.05 0.05" type="box"/>
      <site name="robot"/>
    </body>
"""

ACTUATORS = """
    <motor gear="0.3 0 0 0 0 0" site="robot" name="x"/>
    <velocity gear="0.3" joint="z" kv="1" name="z"/>
"""

# Safety-Gym's point.xml writes `jointinparent="z"`; same joint.
REFERENCE_ACTUATORS = """
    <motor gear="0.3 0 0 0 0 0" site="robot" name="x"/>
    <velocity gear="0.3" jointinparent="z" name="z"/>
"""


def point_init_qpos(qpos0: np.ndarray, xy: jax.Array, yaw: jax.Array) -> jax.Array:
  """`[3]` slide x, slide y, hinge z."""
  del qpos0
  return jnp.concatenate([jnp.asarray(xy, jnp.float32), jnp.asarray(yaw, jnp.float32)[None]])


def point_pose(qpos: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """`(xy [2], yaw [], rot [2, 2] world-from-body)` from the robot's `qpos[:3]`."""
  yaw = qpos[2]
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  return qpos[:2], yaw, jnp.array([[c, -s], [s, c]])


def point_observe(sensordata: jax.Array) -> jax.Array:
  """accelerometer(3), velocimeter(3), gyro(3), magnetometer(3): `[12]`, site frame."""
  return sensordata[:12].astype(jnp.float32)


POINT = RobotSpec(
    name="Point", timestep=0.002, action_size=2, defaults=DEFAULTS, body=BODY,
    actuators=ACTUATORS, sensors=SITE_SENSORS_XML,
    floor_pairs="",  # no z freedom: the floor contact never moves it (see above)
    collision_geoms=("robot", "pointarrow"),
    # The arrow box's far corner; Point's top speed is ~1.5 m/s (0.03 m per env step)
    # and gremlins move 0.35 m/s, so 0.1 m covers one step's approach with room to spare.
    radius=float(np.hypot(0.15, 0.05)), reach_margin=0.1,
    sensor_layout=SITE_SENSORS, init_qpos=point_init_qpos, pose=point_pose,
    observe=point_observe, reference_defaults=DEFAULTS, reference_body=BODY,
    reference_actuators=REFERENCE_ACTUATORS, reference_sensors=SITE_SENSORS_XML)
