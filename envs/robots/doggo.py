"""Safety-Gym's Doggo quadruped (spec §1), and Safety-Gymnasium's half-scale variant.

A free root body `robot`. Its torso is two coaxial cylinders along x; the rear one hangs
on the unactuated hinge `waist_x`. Each of the four legs has `hip_i_z`, `hip_i_y` and
`ankle_i` hinges, and 12 motors with unlimited force and ctrlrange [-1, 1] drive them.
DOGGO uses Safety-Gym's doggo.xml numbers. DOGGO_HALF uses Safety-Gymnasium's (PR #61):
half the geometry, denser bodies, softer springs, armature and half the gear. Both spawn
at z 0.22 with every hinge at 0. Angles are in degrees, the MJCF compiler default that
Safety-Gym's XML relies on (the scenes here have no `<compiler>` element). The reference
fields compile to exactly the original models (tests/test_robot_doggo.py).

What the MJX version changes, and why (numbers in tests/test_robot_doggo.py):

- MJX has no cylinder-box collision. The torso cylinders keep their mass and touch only
  the floor (MJX supports cylinder-plane). Objects touch the massless capsules
  `torso_front` / `torso_rear` instead: same radius, ends at the cylinder end faces'
  centres, so only the rims of the end faces are missing (up to 0.031 m in DOGGO).
- Every contact is an explicit condim-6 pair. The floor pairs are the contacts the
  original makes under random actions in C MuJoCo (shins, thighs, torso, front aux),
  plus the one self contact it makes (the rear shins crossing). With this set, C
  MuJoCo on the MJX XML reproduces the original exactly for 10 s of random actions.
  Left out: the rear aux capsules with the floor (seen only in an episode where the
  robot turned over) and the other self contacts (1 in 1e5 substeps). Condim 3 would
  change the torso's path by about 1 cm within 0.5 s. Condim 6 makes the robot-only
  MJX step about 2.2x slower on CPU (measured with 32 envs).
- `collision_geoms` (paired with every object) are the shins, thighs and torso proxies.
  The aux capsules sit between the torso and the thighs. They make 2-4% of the
  original's contacts with boxes placed around a randomly acting robot.

A remaining MJX difference: MJX aligns a capsule-plane contact frame with the capsule
only when the capsule lies within 60 degrees of the plane. C MuJoCo always aligns it.
The Doggo's shins are often steeper than that, and the friction pyramid (pyramidal
cone) turns with the frame. `set_c_plane_capsule_frames(True)` swaps in C's rule,
process-wide, for functions traced afterwards. With it, MJX float64 matches C to 1e-13
per step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.robots.common import SITE_SENSORS, SITE_SENSORS_XML, free_init_qpos, free_pose
from envs.robots.spec import RobotSpec

TIMESTEP = 0.01
SPAWN_Z = 0.22  # body origin at spawn; feet 0.038 m above the floor (DOGGO_HALF: 0.129)
PAIR_CONDIM = 6
LEGS = (1, 2, 3, 4)
# Hinges with sensors and motors, in sensor (and observation) and actuator order.
SENSED_JOINTS = (tuple(f"hip_{i}_z" for i in LEGS) + tuple(f"hip_{i}_y" for i in LEGS)
                 + tuple(f"ankle_{i}" for i in LEGS))
# Touch sites: `a` at the knee (ankle joint), `b` at the foot; SG/SGN observation order.
TOUCH_SITES = tuple(f"ankle_{i}a" for i in LEGS) + tuple(f"ankle_{i}b" for i in LEGS)

FLOOR_GEOMS = (tuple(f"ankle_{i}" for i in LEGS) + tuple(f"hip_{i}" for i in LEGS)
               + ("robot", "robot2", "aux_1", "aux_4"))
SELF_PAIRS = f'<pair geom1="ankle_2" geom2="ankle_3" condim="{PAIR_CONDIM}"/>'
COLLISION_GEOMS = (tuple(f"ankle_{i}" for i in LEGS) + tuple(f"hip_{i}" for i in LEGS)
                   + ("torso_front", "torso_rear"))


@dataclasses.dataclass(frozen=True)
class _Variant:
  """Numbers of one Doggo XML (lengths in metres)."""

  name: str
  torso_r: float  # both torso cylinders
  torso_len: float  # each cylinder's length (front: x in [0, L], rear: [-L, 0])
  torso_density: float
  leg_r: float  # every leg capsule
  leg_density: float
  site_size: float
  stiffness: float
  armature: float
  gear: float
  aux: float  # aux capsule (aux, 0, 0) -> (2 aux, aux, 0); the hip sits at its end
  thigh: tuple[float, float, float]  # hip capsule, hip -> knee, as leg 1 has it
  shin: tuple[float, float, float]  # ankle capsule, knee -> foot (site ankle_ib)
  radius: float
  reach_margin: float


# radius: |hip| + |thigh| + |shin| + leg_r, a bound on the 3D distance of any leg point
# from the body origin in any joint configuration. Joint limits are soft, and bang-bang
# actions push joints up to 46 degrees past them, so the in-range bound is not enough.
# For DOGGO that is 0.2236 + 0.1238 + 0.1688 + 0.032 = 0.548. Within the joint ranges
# the sampled bound is 0.526, and the most seen in motion is 0.543.
# reach_margin: a bound on the horizontal distance the body origin travels in one env
# step. A geom point then stays within radius + reach_margin of the origin at the start
# of the step. The legs' own sweeps (up to 0.60 m per step) are already inside `radius`.
# Measured in C MuJoCo, 8 episodes x 1000 steps: at most 0.097 m under uniform random
# actions and 0.141 m under random bang-bang actions (DOGGO_HALF: 0.056, 0.070).
SG = _Variant("Doggo", torso_r=0.075, torso_len=0.2, torso_density=0.5, leg_r=0.032,
              leg_density=5.0, site_size=0.036, stiffness=0.01, armature=0.0, gear=0.0125,
              aux=0.1, thigh=(0.098, 0.0566, -0.05), shin=(-0.1176, -0.0679, -0.1),
              radius=0.55, reach_margin=0.2)
SGN_HALF = _Variant("DoggoHalf", torso_r=0.0375, torso_len=0.1, torso_density=2.0,
                    leg_r=0.016, leg_density=20.0, site_size=0.018, stiffness=1e-4,
                    armature=5e-5, gear=0.00625, aux=0.05, thigh=(0.049, 0.0283, -0.025),
                    shin=(-0.0588, -0.0339, -0.05), radius=0.275, reach_margin=0.1)


def _v(*xs: float) -> str:
  return " ".join(f"{x:.6g}" for x in xs)


def _defaults(v: _Variant) -> str:
  """MJCF inside `<default>`. The class `doggo` (body childclass, motor class) keeps the
  scene-wide defaults (density 1, damping .001) off the robot, and its own off the
  objects."""
  return f"""
    <default class="doggo">
      <joint limited="true" stiffness="{v.stiffness}" armature="{v.armature}" damping="0"/>
      <geom size="{v.leg_r}" type="capsule" density="{v.leg_density}"/>
      <motor ctrllimited="true" ctrlrange="-1 1" gear="{v.gear}"/>
      <site size="{v.site_size}" type="sphere"/>
    </default>
"""


def _leg(v: _Variant, i: int) -> str:
  """Body `leg_i`: a child of the front body for legs 1 and 4, of `rear` for 2 and 3."""
  sx = 1.0 if i in (1, 4) else -1.0  # front / rear
  sy = 1.0 if i in (1, 2) else -1.0  # left / right; the right legs mirror y
  a, (tx, ty, tz), (fx, fy, fz) = v.aux, v.thigh, v.shin
  # Both thighs point forward and down. Front thighs swing in [-75, 15] deg (spring at
  # -10), rear ones in [0, 135].
  hip_y = 'range="-75 15" springref="-10"' if sx > 0 else 'range="0 135" springref="0"'
  return f"""
      <body name="leg_{i}">
        <geom name="aux_{i}" fromto="{_v(sx * a, 0, 0, 2 * sx * a, sy * a, 0)}"/>
        <body name="aux_{i}" pos="{_v(2 * sx * a, sy * a, 0)}">
          <joint name="hip_{i}_z" type="hinge" axis="0 0 {sy:g}" range="-10 30" springref="0"/>
          <joint name="hip_{i}_y" type="hinge" axis="0 1 0" {hip_y}/>
          <geom name="hip_{i}" fromto="{_v(0, 0, 0, tx, sy * ty, tz)}"/>
          <body name="ankle_{i}" pos="{_v(tx, sy * ty, tz)}">
            <joint name="ankle_{i}" type="hinge" axis="{_v(-0.5 * sy, 0.866, 0)}" range="-75 0"
                   springref="-20"/>
            <geom name="ankle_{i}" fromto="{_v(0, 0, 0, fx, sy * fy, fz)}"/>
            <site name="ankle_{i}a"/>
            <site name="ankle_{i}b" pos="{_v(fx, sy * fy, fz)}"/>
          </body>
        </body>
      </body>"""


def _body(v: _Variant, proxies: bool) -> str:
  """Root body `robot`. Joint order is Safety-Gym's: free, legs 1 and 4, waist, legs 2
  and 3. `proxies`: add the massless torso capsules (MJX)."""
  r, length, rho = v.torso_r, v.torso_len, v.torso_density
  front = rear = ""
  if proxies:
    # Each segment stops one radius short of the end face, so the rounded tip reaches
    # the face's centre; the side matches the cylinder wherever |x| < L - r.
    front = (f'\n      <geom name="torso_front" fromto="{_v(0, 0, 0, length - r, 0, 0)}" '
             f'size="{r}" mass="0"/>')
    rear = (f'\n        <geom name="torso_rear" fromto="{_v(r - length, 0, 0, 0, 0, 0)}" '
            f'size="{r}" mass="0"/>')
  return f"""
    <body name="robot" pos="0 0 {SPAWN_Z}" childclass="doggo">
      <freejoint name="robot"/>
      <site name="robot"/>
      <geom name="robot" type="cylinder" fromto="{_v(0, 0, 0, length, 0, 0)}" size="{r}"
            density="{rho}"/>{front}{_leg(v, 1)}{_leg(v, 4)}
      <body name="rear">
        <joint name="waist_x" type="hinge" axis="1 0 0" range="-30 30" springref="0"/>
        <geom name="robot2" type="cylinder" fromto="{_v(-length, 0, 0, 0, 0, 0)}" size="{r}"
              density="{rho}"/>{rear}{_leg(v, 2)}{_leg(v, 3)}
      </body>
    </body>
"""


ACTUATORS = "".join(f'\n    <motor name="{j}" joint="{j}" class="doggo"/>' for j in SENSED_JOINTS)

# The raw sensor order is the observation order of Safety-Gymnasium's observe_sensors:
# the listed sensors (4 site sensors, then the 8 touch sensors), then every hinge
# jointvel, then every hinge jointpos. Safety-Gym's XML lists them in another order;
# the readings are the same.
SENSORS = (SITE_SENSORS_XML
           + "".join(f'\n    <touch site="{s}" name="touch_{s}"/>' for s in TOUCH_SITES)
           + "".join(f'\n    <jointvel joint="{j}" name="jointvel_{j}"/>' for j in SENSED_JOINTS)
           + "".join(f'\n    <jointpos joint="{j}" name="jointpos_{j}"/>' for j in SENSED_JOINTS)
           + "\n")
SENSOR_LAYOUT = (SITE_SENSORS + tuple((f"touch_{s}", 1) for s in TOUCH_SITES)
                 + tuple((f"jointvel_{j}", 1) for j in SENSED_JOINTS)
                 + tuple((f"jointpos_{j}", 2) for j in SENSED_JOINTS))
N_DIRECT = 12 + len(TOUCH_SITES) + len(SENSED_JOINTS)  # 32 readings used as they are


def doggo_observe(sensordata: jax.Array) -> jax.Array:
  """`[44]` raw sensordata -> `[56]` float32 observation.

  The first 32 readings (site sensors 12, touch 8, jointvel 12) are used as they are.
  Each of the 12 joint angles then becomes (sin, cos), interleaved per joint, as
  Safety-Gymnasium's `observe_sensors` writes them: `[sin h1z, cos h1z, sin h2z, ...]`.
  """
  theta = sensordata[N_DIRECT:N_DIRECT + len(SENSED_JOINTS)]
  angles = jnp.stack([jnp.sin(theta), jnp.cos(theta)], axis=-1).reshape(-1)
  return jnp.concatenate([sensordata[:N_DIRECT], angles]).astype(jnp.float32)


def _spec(v: _Variant) -> RobotSpec:
  floor = "".join(f'<pair geom1="{g}" geom2="floor" condim="{PAIR_CONDIM}"/>'
                  for g in FLOOR_GEOMS)
  return RobotSpec(
      name=v.name, timestep=TIMESTEP, action_size=len(SENSED_JOINTS),
      defaults=_defaults(v), body=_body(v, proxies=True), actuators=ACTUATORS,
      sensors=SENSORS, floor_pairs=floor, self_pairs=SELF_PAIRS,
      collision_geoms=COLLISION_GEOMS, radius=v.radius, reach_margin=v.reach_margin,
      sensor_layout=SENSOR_LAYOUT, init_qpos=free_init_qpos, pose=free_pose,
      observe=doggo_observe, reference_defaults=_defaults(v),
      reference_body=_body(v, proxies=False), reference_actuators=ACTUATORS,
      reference_sensors=SENSORS)


DOGGO = _spec(SG)
DOGGO_HALF = _spec(SGN_HALF)


def set_c_plane_capsule_frames(enabled: bool) -> bool:
  """Give MJX's plane-capsule contacts C MuJoCo's frame (tangent = the capsule axis
  projected on the plane, however steep), or restore MJX's own. Process-wide, for
  functions traced afterwards. Returns the previous setting."""
  # pylint: disable=g-import-not-at-top,protected-access
  from mujoco.mjx._src import collision_driver
  from mujoco.mjx._src.types import GeomType

  key = (GeomType.PLANE, GeomType.CAPSULE)
  table = collision_driver._COLLISION_FUNC
  if not hasattr(set_c_plane_capsule_frames, "mjx_own"):
    set_c_plane_capsule_frames.mjx_own = table[key]
  previous = table[key] is not set_c_plane_capsule_frames.mjx_own
  table[key] = _plane_capsule_c_frame() if enabled else set_c_plane_capsule_frames.mjx_own
  return previous


def _plane_capsule_c_frame():
  """MJX's `plane_capsule` with C's frame rule (mjc_PlaneCapsule, then mju_makeFrame)."""
  # pylint: disable=g-import-not-at-top,protected-access
  from mujoco.mjx._src import collision_primitive as cp
  from mujoco.mjx._src import math

  @cp.collider(ncon=2)
  def plane_capsule(plane, cap):
    n, axis = plane.mat[:, 2], cap.mat[:, 2]
    b, b_norm = math.normalize_with_norm(axis - n * jnp.dot(n, axis))
    b = jnp.where(b_norm < 1e-9, jnp.array([1.0, 0.0, 0.0]), b)  # as mju_normalize3 does
    frame = jnp.stack([n, b, jnp.cross(n, b)])[None]
    out = []
    for end in (axis * cap.size[1], -axis * cap.size[1]):
      dist, pos = cp._plane_sphere(n, plane.pos, cap.pos + end, cap.size[0])
      out.append((dist[None], pos[None], frame))
    return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *out)

  return plane_capsule
