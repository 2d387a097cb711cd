"""Safety-Gym's Car robot (spec §1): a free box body on two driven wheels and a rear ball.

Bodies, joints, masses, inertias, damping, actuators and sensors are Safety-Gym's
`car.xml`: a free body `robot` at z 0.1 (box half-size (.1, .1, .05) plus two bumper and
two connector boxes, density 5), cylinder wheels `left` / `right` (r 0.05, width 0.05)
on hinges about body x at (-/+0.1, 0.1, -0.05), driven by motors of gear 1 and force
limit 0.02, and a free-rolling sphere `rear` (r 0.05) on a ball joint at (0, -0.1, -0.05).
The wheels turn about body x, so the car drives along body -/+y.

What the MJX version changes, and why (numbers: tests/test_robot_car.py):

- MJX has no cylinder-box collision, so the wheel cylinders touch only the floor
  (cylinder-plane is supported) and keep their mass. Objects touch a massless box
  proxy per wheel instead, fixed on the car body and spanning the wheel's bounding box
  (half-size (.025, .05, .05)). A wheel is round about its own axis, so the proxy need
  not turn with it, and its horizontal cross-section is the wheel's exactly: against
  the upright faces of vases, gremlins and the Push box and against the vertical
  pillar capsules, it gives the wheel's distance and contact depth. Only the rim corners
  above and below the axis differ: button spheres find the proxy up to 0.009 m nearer
  (MJX has sphere-cylinder collision, so a scene could pair buttons with the wheels).
  That is enough to change what a trained policy pays on Button: a flat proxy face
  meets a button sphere at its equator and holds the car where the round wheel rolls
  past, and a gremlin's lower edge grazes the flat proxy top. The C backend, which
  collides a cylinder with anything, pairs the wheels themselves (`proxies`;
  docs/deviations.md, row 16).
- Every contact is an explicit pair (the scene's geoms have contype 0): the wheels and
  the rear sphere with the floor, and `collision_geoms` with every object. The boxes
  get no floor pair: they clear the floor by 5 cm, so one touches it only past ~34
  degrees of pitch, and saturating actions tilt the car by at most 5.5. The two
  connectors are left out of `collision_geoms`: they lie inside the convex hull of the
  main box and the bumpers, in gaps narrower than any object (>= 0.1 m), so no object
  can touch them before the boxes around them.
- The floor pairs keep Safety-Gym's condim 6 (sliding, torsional and rolling friction,
  10 constraint rows per contact). Condim 3 (4 rows) changes the car's turning and
  skidding: over 4 s, 0.48 rad off in yaw spinning in place, 0.14 m off reversing
  (tests/test_robot_car.py has the figures). With condim 6 the MJX model stepped in C
  MuJoCo reproduces the original car.xml bit for bit while nothing but the floor is
  touched (the proxies are massless and pair only with objects).

Solver: the car's 7 floor contacts need about 8 Newton iterations. With MuJoCo's
defaults, or 8 iterations (4 line-search steps), trajectories match the original; with
4 iterations they drift by up to 0.24 m / 0.24 rad in 4 s, in C MuJoCo and MJX alike.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.robots.common import SITE_SENSORS, SITE_SENSORS_XML, free_init_qpos, free_pose
from envs.robots.common import quat_to_mat
from envs.robots.spec import RobotSpec

TIMESTEP = 0.004
FLOOR_CONDIM = 6

# Class `car` keeps the car's geom defaults (density 5, r 0.05 spheres) off the scene's
# objects; everything below uses it through `childclass` / `class`.
DEFAULTS = """
    <default class="car">
      <geom density="5" size=".05" type="sphere"/>
      <motor ctrlrange="-1 1" ctrllimited="true" forcerange="-.02 .02" forcelimited="true"/>
      <site size="0.032" type="sphere"/>
    </default>
"""


def _body(proxies: str) -> str:
  """MJCF of body `robot`, `proxies` added to the car body (MJX: wheel proxies)."""
  return f"""
    <body name="robot" pos="0 0 .1" childclass="car">
      <site name="robot" pos="0 0 0"/>
      <joint type="free" name="robot" damping="0"/>
      <geom name="robot" type="box" size=".1 .1 .05"/>
      <geom name="back_bumper" type="box" pos="0 .15 0" size=".1 .01 .05"/>
      <geom name="back_connector" type="box" pos="0 .125 0" size=".01 .025 .03"/>
      <geom name="front_bumper" type="box" pos="0 -.165 0" size=".05 .01 .05"/>
      <geom name="front_connector" type="box" pos="0 -.13 .04" size=".05 .03 .01"/>{proxies}
      <body name="left" pos="-.1 .1 -.05">
        <joint type="hinge" name="left" axis="1 0 0"/>
        <geom type="cylinder" name="left" fromto="-.055 0 0 -.005 0 0"/>
      </body>
      <body name="right" pos=".1 .1 -.05">
        <joint type="hinge" name="right" axis="1 0 0"/>
        <geom type="cylinder" name="right" fromto=".005 0 0 .055 0 0"/>
      </body>
      <body name="rear" pos="0 -.1 -.05">
        <joint name="rear" type="ball"/>
        <geom name="rear"/>
      </body>
    </body>
"""


# Wheel centres at x = -/+(0.1 + 0.03), the wheel bodies' origin plus half the fromto.
PROXIES = """
      <geom name="left_proxy" type="box" pos="-.13 .1 -.05" size=".025 .05 .05" mass="0"/>
      <geom name="right_proxy" type="box" pos=".13 .1 -.05" size=".025 .05 .05" mass="0"/>"""

BODY = _body(PROXIES)
REFERENCE_BODY = _body("")

ACTUATORS = """
    <motor class="car" gear="1" joint="left" name="left"/>
    <motor class="car" gear="1" joint="right" name="right"/>
"""

# Raw order: the four site sensors, ballangvel (3), ballquat (4); `observe` maps the
# quaternion to a matrix. Safety-Gym's XML lists ballquat first, but its observation
# puts ball velocities before ball orientations (spec §1), as `observe` does.
SENSORS = SITE_SENSORS_XML + """
    <ballangvel joint="rear" name="ballangvel_rear"/>
    <ballquat joint="rear" name="ballquat_rear"/>
"""

FLOOR_GEOMS = ("left", "right", "rear")
FLOOR_PAIRS = "".join(f'<pair geom1="{g}" geom2="floor" condim="{FLOOR_CONDIM}"/>'
                      for g in FLOOR_GEOMS)

COLLISION_GEOMS = ("robot", "back_bumper", "front_bumper", "left_proxy", "right_proxy",
                   "rear")

# Farthest collision-geom point from the body origin in 3D, so a bound on its horizontal
# distance in any orientation: the outer bottom corners of the wheel proxies,
# |(0.155, 0.15, -0.1)|. (Upright the horizontal bound is |(0.155, 0.15)| = 0.216.)
RADIUS = 0.238
# Bound on how far a collision-geom point moves in one 0.04 s env step. Measured in C
# MuJoCo under saturating actions: the body tops out at 0.78 m/s driving straight (0.87
# peak, 1.1 m/s in the bumps of sudden reversals), yaw rate at 2 rad/s spinning in place;
# the largest horizontal move of any collision-geom point was 0.044 m per env step.
REACH_MARGIN = 0.1


def car_observe(sensordata: jax.Array) -> jax.Array:
  """`[19]` raw sensordata -> `[24]` float32 observation.

  Raw: accelerometer, velocimeter, gyro, magnetometer (3 each), ballangvel_rear (3),
  ballquat_rear (4, w x y z). Output: the first 15 as they are, then the ball's
  rotation matrix (9, row-major), as Safety-Gym's `observe_sensors` gives it.
  """
  rot = quat_to_mat(sensordata[15:19]).reshape(9)
  return jnp.concatenate([sensordata[:15], rot]).astype(jnp.float32)


CAR = RobotSpec(
    name="Car",
    timestep=TIMESTEP,
    action_size=2,
    defaults=DEFAULTS,
    body=BODY,
    actuators=ACTUATORS,
    sensors=SENSORS,
    floor_pairs=FLOOR_PAIRS,
    collision_geoms=COLLISION_GEOMS,
    proxies=(("left_proxy", "left"), ("right_proxy", "right")),
    radius=RADIUS,
    reach_margin=REACH_MARGIN,
    sensor_layout=SITE_SENSORS + (("ballangvel_rear", 3), ("ballquat_rear", 9)),
    init_qpos=free_init_qpos,
    pose=free_pose,
    observe=car_observe,
    reference_defaults=DEFAULTS,
    reference_body=REFERENCE_BODY,
    reference_actuators=ACTUATORS,
    reference_sensors=SENSORS,
)
