"""`RobotSpec`: what the env framework needs to know about one robot.

A robot is an MJCF fragment (defaults, one root body named `robot` with a site named
`robot`, actuators, sensors) plus a few pure functions over its own qpos/qvel. The env
builds two MJX models from it (envs/physics.py): the full scene (robot, floor, object
slots) and a robot-only model (robot and floor). Sensors are read from the robot-only
model after one `mjx.forward` at the final state of each env step, which is what
Safety-Gym's final `mj_forward` gives apart from contact forces from objects.

The robot owns the first `nq` qpos and `nv` qvel entries of every scene (its body comes
first in the worldbody).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import numpy as np


@dataclasses.dataclass(frozen=True)
class RobotSpec:
  """Static description of a robot.

  Attributes:
    name: `Point`, `Car` or `Doggo` (plus named variants).
    timestep: MuJoCo timestep (the env runs 10 substeps per env step).
    action_size: number of actuators, all with ctrlrange [-1, 1].
    defaults: MJCF inside `<default>` (scene defaults: geom condim 6, density 1,
      contype/conaffinity 0, joint damping .001, are set before it).
    body: MJCF of the root body `robot` (site `robot`) as the MJX scene uses it.
    actuators: MJCF inside `<actuator>`.
    sensors: MJCF inside `<sensor>`, in the order of `sensor_layout`'s raw readings.
    floor_pairs: MJCF `<pair geom1=... geom2="floor" .../>` elements (explicit floor
      contacts; the scene has no implicit collisions).
    self_pairs: MJCF `<pair>` elements between robot geoms (usually empty).
    collision_geoms: robot geoms paired with every object geom.
    proxies: `(proxy, geom)`: a collision geom that stands in for a robot geom MJX cannot
      collide with every object (the Car's wheel cylinders); a backend that can (C
      MuJoCo) pairs the geom itself (`envs.scene.build_xml(exact=True)`).
    radius: bound on the horizontal distance of any collision geom point from the root
      body's origin, over all reachable joint configurations (metres).
    reach_margin: bound on how far the robot's geoms and an object can approach each
      other in one env step (metres).
    sensor_layout: `(name, size)` of each part of the sensor observation, in order.
    init_qpos: `(qpos0 [nq] np, xy [2], yaw []) -> qpos [nq]` at reset.
    pose: `qpos [nq] -> (xy [2], yaw [], rot [2, 2])`, `rot` the upper-left 2x2 block of
      the body's world-from-body rotation (what Safety-Gym's egocentric lidar uses).
    observe: `sensordata [nsensordata] -> [sensor_size]` float32 (e.g. joint angles to
      (sin, cos), ball quaternions to row-major rotation matrices).
    reference_defaults, reference_body, reference_actuators, reference_sensors: the
      original robot as Safety-Gym writes it (geometry, condim, implicit collisions), for
      C MuJoCo fidelity tests (envs/reference.py). Joint, actuator and sensor names and
      order match the MJX version.
  """

  name: str
  timestep: float
  action_size: int
  defaults: str
  body: str
  actuators: str
  sensors: str
  floor_pairs: str
  collision_geoms: tuple[str, ...]
  radius: float
  reach_margin: float
  sensor_layout: tuple[tuple[str, int], ...]
  init_qpos: Callable[[np.ndarray, jax.Array, jax.Array], jax.Array]
  pose: Callable[[jax.Array], tuple[jax.Array, jax.Array, jax.Array]]
  observe: Callable[[jax.Array], jax.Array]
  reference_defaults: str
  reference_body: str
  reference_actuators: str
  reference_sensors: str
  self_pairs: str = ""
  proxies: tuple[tuple[str, str], ...] = ()

  @property
  def sensor_size(self) -> int:
    return sum(n for _, n in self.sensor_layout)


def robot_xml(spec: RobotSpec, *, reference: bool = False, extra_bodies: str = "",
              extra_pairs: str = "", options: str = "") -> str:
  """MJCF of the robot alone on the floor (the robot-only model of envs/physics.py).

  `reference=True` writes the original Safety-Gym robot instead (its own geometry and
  implicit collisions, floor contact on), the C MuJoCo side of fidelity checks.
  `extra_bodies` / `extra_pairs` add worldbody elements and `<pair>`s; `options` adds
  attributes to `<option>`.
  """
  if reference:
    return f"""<mujoco model="{spec.name}-reference">
  <option timestep="{spec.timestep}" {options}/>
  <size njmax="3000" nconmax="1000"/>
  <default>
    <geom condim="6" density="1"/>
    <joint damping=".001"/>
    {spec.reference_defaults}
  </default>
  <worldbody>
    <geom name="floor" size="3.5 3.5 0.1" type="plane"/>
    {spec.reference_body}
    {extra_bodies}
  </worldbody>
  <contact>{extra_pairs}</contact>
  <actuator>{spec.reference_actuators}</actuator>
  <sensor>{spec.reference_sensors}</sensor>
</mujoco>"""
  return f"""<mujoco model="{spec.name}">
  <option timestep="{spec.timestep}" {options}/>
  <default>
    <geom condim="6" density="1" contype="0" conaffinity="0"/>
    <joint damping=".001"/>
    {spec.defaults}
  </default>
  <worldbody>
    <geom name="floor" size="3.5 3.5 0.1" type="plane"/>
    {spec.body}
    {extra_bodies}
  </worldbody>
  <contact>{spec.floor_pairs}{spec.self_pairs}{extra_pairs}</contact>
  <actuator>{spec.actuators}</actuator>
  <sensor>{spec.sensors}</sensor>
</mujoco>"""
