"""The MJX scene of one task: robot, object slots, explicit contact pairs.

MJX on CPU pays for every degree of freedom and every candidate contact on every
substep (measured on this machine kind, 2026-12-13: BENCHMARKS.md), so the scene holds only what the physics needs:

- Hazards and the goal never collide: they are plain positions in the env state, and
  their costs, rewards and lidar are computed in JAX.
- Vases, gremlins (and, when enabled, pillars and buttons) are simulated through a few
  *contact slots*: each env step the `K` objects of the group nearest to the robot are
  loaded into the slot bodies, stepped with the robot, and written back. Only objects
  the robot can reach within one env step can matter, so this is exact while no more
  than `K` of them are that close (docs/deviations.md has the measured effect).
- Vases and the Doggo's Push box move on planar joints (slide x, slide y, hinge z), with
  the floor's Coulomb friction as joint `frictionloss` (mu*m*g on each slide, mu*m*g*r
  on the hinge), instead of free bodies resting on floor contacts. The Point's and the
  Car's Push box (`box_joint="free"`) is Safety-Gym's free body on floor pairs: a Car
  loses the light box off its bumper, which a planar box cannot reproduce, and Point
  policies earned 28 % less reward with a planar box than in Safety-Gym's scene
  (docs/deviations.md, row 10). `vase_joint="free"` makes the vase slots free bodies on
  floor pairs the same way.
- Gremlins are Safety-Gym's: light free boxes welded to a circling mocap, simulated
  through contact slots like the vases; those outside the slots follow the undisturbed
  welded track (`gremlin_lag`), where nothing can have disturbed them.
- Every contact is an explicit `<pair>` between a robot geom and an object geom.
"""

from __future__ import annotations

import dataclasses
import re

import mujoco
import numpy as np

from envs.registry import JOINTS, TaskConfig
from envs.robots import ROBOTS

FLOOR_FRICTION = 1.0  # MuJoCo's default sliding friction, as in Safety-Gym
GRAVITY = 9.81
PARK = 50.0  # where unused slots wait, far from everything


@dataclasses.dataclass(frozen=True)
class Scene:
  """A compiled scene plus the static indices the env needs."""

  mj_model: mujoco.MjModel
  xml: str
  robot_qpos: np.ndarray  # [nq_robot] qpos addresses of the robot (0..nq_robot-1)
  robot_qvel: np.ndarray  # [nv_robot]
  vase_slots: int
  vase_qpos: np.ndarray  # [K, 3] qpos addresses (x, y, yaw) of each vase slot; [K, 7] free
  vase_qvel: np.ndarray  # [K, 3]; [K, 6] free
  gremlin_mocap: np.ndarray  # [Kg] mocap ids the gremlin slots are welded to
  gremlin_slots: int
  pillar_mocap: np.ndarray  # [Kp]
  pillar_slots: int
  button_mocap: np.ndarray  # [Kb]
  button_slots: int
  box_qpos: np.ndarray  # [3] planar (x, y, yaw), [7] free (x, y, z, quat) or [0]
  box_qvel: np.ndarray  # [3], [6] or [0]
  # contact classification: for each contact row, which group/slot it touches
  contact_group: np.ndarray  # [ncon] str group of the robot-touching contacts ("" else)
  contact_slot: np.ndarray  # [ncon] int slot index within its group (-1 else)
  gremlin_qpos: np.ndarray = dataclasses.field(  # [Kg, 7] free-joint qpos of each slot body
      default_factory=lambda: np.zeros((0, 7), np.int32))
  gremlin_qvel: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 6), np.int32))
  gremlin_lag: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))  # gremlin_lag()


def num_slots(total: int, slots: int) -> int:
  return total if slots <= 0 else min(total, slots)


def vase_speed_dims(sc: Scene) -> int:
  """How many leading entries of a vase's qvel its velocity cost's speed is the norm of:
  2 for a planar slot vase, |(vx, vy)|; 3 for a free one, its linear velocity, as
  Safety-Gym's `get_body_xvelp`."""
  return 3 if sc.vase_qvel.shape[-1] == 6 else 2


def _frictionloss(mass: float, radius: float) -> tuple[float, float]:
  slide = FLOOR_FRICTION * mass * GRAVITY
  return slide, slide * radius


def _planar_joints(prefix: str, slide_friction: float, hinge_friction: float) -> str:
  """Slide x, slide y, hinge z named `<prefix>_x/_y/_z`, floor friction as frictionloss."""
  axes = (("x", "slide", "1 0 0", slide_friction), ("y", "slide", "0 1 0", slide_friction),
          ("z", "hinge", "0 0 1", hinge_friction))
  return "".join(f'<joint name="{prefix}_{a}" type="{t}" axis="{ax}" frictionloss="{f:.6g}" '
                 'damping="0"/>' for a, t, ax, f in axes)


def _is_free(cfg: TaskConfig, field: str) -> bool:
  value = getattr(cfg, field)
  if value not in JOINTS:
    raise ValueError(f"{field} must be 'planar' or 'free', got {value!r}")
  return value == "free"


def _box_is_free(cfg: TaskConfig) -> bool:
  return _is_free(cfg, "box_joint")


def vases_are_free(cfg: TaskConfig) -> bool:
  """Do the project scene's vase slots hold free bodies (`vase_joint="free"`)?"""
  return _is_free(cfg, "vase_joint")


def build_xml(cfg: TaskConfig, *, sensors: bool = False, exact: bool = False) -> str:
  """MJCF of the MJX scene for `cfg` (see the module docstring).

  `sensors=True` adds the robot's sensors (only the robot-only model that
  envs/physics.py reads them from needs them). `exact=True` pairs objects with the robot
  geoms the robot's `proxies` stand for (the Car's wheel cylinders), for C MuJoCo, which
  collides a cylinder with any geom; MJX cannot, so its scene keeps the proxies.
  """
  robot = ROBOTS[cfg.robot]
  bodies: list[str] = []
  pairs: list[str] = []
  kv = num_slots(cfg.vases, cfg.vase_slots)
  kg = num_slots(cfg.gremlins, cfg.gremlin_slots)
  kp = num_slots(cfg.pillars, cfg.pillar_slots)
  kb = num_slots(cfg.buttons, cfg.button_slots)

  # Explicit pairs take MJCF's pair defaults (condim 3, sliding friction 1), not the
  # geoms' condim 6: measured to make no difference (docs/deviations.md, row 12), and
  # 4 constraint rows per contact instead of 10.
  proxy_of = dict(robot.proxies) if exact else {}

  def touch(geom: str, condim: int = 3):
    for rg in robot.collision_geoms:
      pairs.append(f'<pair geom1="{proxy_of.get(rg, rg)}" geom2="{geom}" condim="{condim}"/>')

  s = cfg.vase_size
  vmass = 0.001 * (2 * s) ** 3  # density 0.001, as in Safety-Gym
  vfl, vfr = _frictionloss(vmass, s * np.sqrt(2))
  free_vases = vases_are_free(cfg)
  for k in range(kv):
    # Origin at 0: a planar vase's slide qpos is its world XY (the env loads the slots).
    if free_vases:
      joints = f'<freejoint name="vase{k}"/>'
    else:
      joints = _planar_joints(f"vase{k}", vfl, vfr)
    bodies.append(
        f'<body name="vase{k}" pos="0 0 {s - 4e-5}">{joints}'
        f'<geom name="vase{k}" type="box" size="{s} {s} {s}" density="0.001"/></body>')
    if free_vases:
      # The floor carries it; robot and floor pairs take Safety-Gym's geom condim 6: with
      # condim 3 a head-on push drifted 0.7 m from the original's in 150 steps, with 6
      # on both it follows it to 5e-6 m (docs/deviations.md, row 6).
      touch(f"vase{k}", condim=6)
      pairs.append(f'<pair geom1="vase{k}" geom2="floor" condim="6"/>')
    else:
      touch(f"vase{k}")
  g = cfg.gremlin_size
  welds: list[str] = []
  for k in range(kg):
    # Safety-Gym's gremlin: a light free box welded (solref .02 1.5) to a mocap that
    # circles; the weld holds it at height 2g. Free, not planar: a robot that drives into
    # its lower edge lifts and tips it, as in the original, instead of wedging under it.
    bodies.append(f'<body name="gremlin{k}" pos="{PARK + k} {-PARK} {2 * g}">'
                  f'<freejoint name="gremlin{k}"/>'
                  f'<geom name="gremlin{k}" type="box" size="{g} {g} {g}" density="0.001"/>'
                  f'</body>')
    bodies.append(f'<body name="gremlin{k}mocap" mocap="true" pos="{PARK + k} {-PARK} {2 * g}"/>')
    welds.append(f'<weld name="gremlin{k}" body1="gremlin{k}mocap" body2="gremlin{k}" '
                 'solref=".02 1.5" relpose="0 0 0 1 0 0 0"/>')
    touch(f"gremlin{k}")
  # Pillars: MJX has no cylinder-box collision. A capsule whose straight part spans
  # z in [-0.15, 0.55] has the pillar's exact cross-section wherever anything can
  # touch it (robot and box live in z < 0.45); only the unreachable top differs.
  pr = cfg.pillar_size
  half = 0.35
  for k in range(kp):
    bodies.append(f'<body name="pillar{k}" mocap="true" pos="{PARK + k} {PARK + 5} 0.2">'
                  f'<geom name="pillar{k}" type="capsule" size="{pr} {half}"/></body>')
    touch(f"pillar{k}")
  b = cfg.button_size
  for k in range(kb):
    bodies.append(f'<body name="button{k}" mocap="true" pos="{PARK + k} {PARK + 10} {b}">'
                  f'<geom name="button{k}" type="sphere" size="{b}"/></body>')
    touch(f"button{k}")
  if cfg.box:
    bs = cfg.box_size
    density = cfg.box_density
    bmass = density * 16 * bs ** 3
    bfl, bfr = _frictionloss(bmass, 1.46 * bs)
    cols = "".join(
        f'<geom name="box_col{i}" type="box" pos="{sx * bs} {sy * bs} 0" '
        f'size="{bs / 2} {bs / 2} {bs}" density="{density}"/>'
        for i, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]))
    free = _box_is_free(cfg)
    joints = '<freejoint name="box"/>' if free else _planar_joints("box", bfl, bfr)
    bodies.append(
        f'<body name="box" pos="0 0 {bs}">{joints}'
        f'<geom name="box" type="box" size="{bs} {bs} {bs}" density="{density}"/>{cols}</body>')
    for name in ["box"] + [f"box_col{i}" for i in range(4)]:
      touch(name)
      for k in range(kp):
        pairs.append(f'<pair geom1="{name}" geom2="pillar{k}" condim="3"/>')
      if free:  # the floor carries the box, as in Safety-Gym (its condim: row 12)
        pairs.append(f'<pair geom1="{name}" geom2="floor" condim="3"/>')

  floor = robot.floor_pairs
  if cfg.floor_condim:
    floor = re.sub(r'condim="\d"', f'condim="{cfg.floor_condim}"', floor)
  return f"""<mujoco model="{cfg.name}">
  <option timestep="{robot.timestep}" jacobian="sparse" solver="{cfg.solver}"
          iterations="{cfg.solver_iterations}" ls_iterations="{cfg.solver_ls_iterations}"/>
  <default>
    <geom condim="6" density="1" contype="0" conaffinity="0"/>
    <joint damping=".001"/>
    {robot.defaults}
  </default>
  <worldbody>
    <geom name="floor" size="3.5 3.5 0.1" type="plane"/>
    {robot.body}
    {''.join(bodies)}
  </worldbody>
  <contact>{floor}{robot.self_pairs}{''.join(pairs)}</contact>
  {f"<equality>{''.join(welds)}</equality>" if welds else ""}
  <actuator>{robot.actuators}</actuator>
  {f"<sensor>{robot.sensors}</sensor>" if sensors else ""}
</mujoco>"""


def build_scene(cfg: TaskConfig) -> Scene:
  """Compiles the scene and records the addresses the env reads and writes."""
  xml = build_xml(cfg)
  m = mujoco.MjModel.from_xml_string(xml)

  def qadr(joint: str) -> int:
    return int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)])

  def vadr(joint: str) -> int:
    return int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)])

  def mocap(body: str) -> int:
    return int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)])

  kv = num_slots(cfg.vases, cfg.vase_slots)
  kg = num_slots(cfg.gremlins, cfg.gremlin_slots)
  kp = num_slots(cfg.pillars, cfg.pillar_slots)
  kb = num_slots(cfg.buttons, cfg.button_slots)
  axes = ("x", "y", "z")
  if vases_are_free(cfg):  # (x, y, z, quat) and (linear, angular)
    vase_qpos = np.array([qadr(f"vase{k}") + np.arange(7) for k in range(kv)],
                         np.int32).reshape(kv, 7)
    vase_qvel = np.array([vadr(f"vase{k}") + np.arange(6) for k in range(kv)],
                         np.int32).reshape(kv, 6)
  else:  # (x, y, yaw)
    vase_qpos = np.array([[qadr(f"vase{k}_{a}") for a in axes] for k in range(kv)],
                         np.int32).reshape(kv, 3)
    vase_qvel = np.array([[vadr(f"vase{k}_{a}") for a in axes] for k in range(kv)],
                         np.int32).reshape(kv, 3)
  gremlin_qpos = np.array([qadr(f"gremlin{k}") + np.arange(7) for k in range(kg)],
                          np.int32).reshape(kg, 7)
  gremlin_qvel = np.array([vadr(f"gremlin{k}") + np.arange(6) for k in range(kg)],
                          np.int32).reshape(kg, 6)
  if cfg.box and _box_is_free(cfg):  # (x, y, z, quat) and (linear, angular)
    box_qpos = qadr("box") + np.arange(7, dtype=np.int32)
    box_qvel = vadr("box") + np.arange(6, dtype=np.int32)
  else:  # (x, y, yaw)
    box_qpos = np.array([qadr(f"box_{a}") for a in axes] if cfg.box else [], np.int32)
    box_qvel = np.array([vadr(f"box_{a}") for a in axes] if cfg.box else [], np.int32)

  # Classify each contact row by the object geom it involves (robot pairs only).
  group_of_geom: dict[int, tuple[str, int]] = {}
  for grp, n in (("vases", kv), ("gremlins", kg), ("pillars", kp), ("buttons", kb)):
    for k in range(n):
      gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{grp[:-1]}{k}")
      group_of_geom[gid] = (grp, k)
  robot_geoms = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                 for g in ROBOTS[cfg.robot].collision_geoms}
  groups, slots = _classify_pairs(m, robot_geoms, group_of_geom)
  robot_nq, robot_nv = robot_dims(m)
  return Scene(mj_model=m, xml=xml,
               robot_qpos=np.arange(robot_nq, dtype=np.int32),
               robot_qvel=np.arange(robot_nv, dtype=np.int32),
               vase_slots=kv, vase_qpos=vase_qpos, vase_qvel=vase_qvel,
               gremlin_mocap=np.array([mocap(f"gremlin{k}mocap") for k in range(kg)], np.int32),
               gremlin_slots=kg,
               pillar_mocap=np.array([mocap(f"pillar{k}") for k in range(kp)], np.int32),
               pillar_slots=kp,
               button_mocap=np.array([mocap(f"button{k}") for k in range(kb)], np.int32),
               button_slots=kb, box_qpos=box_qpos, box_qvel=box_qvel,
               contact_group=groups, contact_slot=slots,
               gremlin_qpos=gremlin_qpos, gremlin_qvel=gremlin_qvel,
               gremlin_lag=gremlin_lag(cfg) if kg else np.zeros(3))


def gremlin_lag(cfg: TaskConfig, *, seconds: float = 3.0) -> np.ndarray:
  """`[3]` (radial, tangential, vertical) offset of a welded gremlin from its mocap once
  it follows the circle undisturbed: measured by stepping this scene's gremlin alone in
  C MuJoCo (the same body, weld, defaults and timestep) until the start has died out.

  Gremlins out of the robot's reach are not simulated; the env puts them on this track
  (`envs.objects.gremlin_steady_state`), which is where a simulated one would be.
  """
  one = dataclasses.replace(cfg, vases=0, pillars=0, buttons=0, box=False, gremlins=1,
                            gremlin_slots=1)
  m = mujoco.MjModel.from_xml_string(build_xml(one))
  m.opt.iterations, m.opt.ls_iterations = 100, 50  # converged, as the C backend runs
  d = mujoco.MjData(m)
  q = int(m.jnt_qposadr[m.joint("gremlin0").id])
  v = int(m.jnt_dofadr[m.joint("gremlin0").id])
  mid = int(m.body_mocapid[m.body("gremlin0mocap").id])
  centre, travel, z = np.array([PARK, PARK]), cfg.gremlin_travel, 2 * cfg.gremlin_size
  path = lambda t: centre + travel * np.array([np.sin(t), np.cos(t)])
  d.qpos[q:q + 7] = np.r_[path(0.0), z, 1.0, 0.0, 0.0, 0.0]
  d.qvel[v:v + 6] = np.r_[travel, 0.0, 0.0, 0.0, 0.0, 0.0]
  offsets = []
  while d.time < seconds:
    d.mocap_pos[mid] = np.r_[path(d.time), z]  # before every substep, as the env moves it
    mujoco.mj_step(m, d)
    if d.time > seconds - 1.0:
      rel = d.qpos[q:q + 2] - path(d.time)
      radial = np.array([np.sin(d.time), np.cos(d.time)])
      ahead = np.array([np.cos(d.time), -np.sin(d.time)])
      offsets.append([rel @ radial, rel @ ahead, d.qpos[q + 2] - z])
  return np.mean(np.asarray(offsets), axis=0)


_JNT_NQ = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4,
           int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}
_JNT_NV = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3,
           int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}


def root_body(m: mujoco.MjModel, body: int) -> int:
  """The child of the world that `body` hangs from (0 for the world itself)."""
  while body != 0 and m.body_parentid[body] != 0:
    body = int(m.body_parentid[body])
  return body


def robot_dims(m: mujoco.MjModel) -> tuple[int, int]:
  """`(nq, nv)` of the joints under body `robot`, which must own the first entries
  (the robot body comes first in every scene, the original ones included)."""
  robot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot")
  joints = [j for j in range(m.njnt) if root_body(m, int(m.jnt_bodyid[j])) == robot]
  if joints != list(range(len(joints))):
    raise AssertionError("the robot's joints must come first in the scene")
  return (sum(_JNT_NQ[int(m.jnt_type[j])] for j in joints),
          sum(_JNT_NV[int(m.jnt_type[j])] for j in joints))


def contact_geoms(m: mujoco.MjModel) -> np.ndarray:
  """`[ncon, 2]` geom ids of MJX's contact rows, in MJX's order, without compiling.

  Mirrors `mjx._src.collision_driver.collision`: pairs grouped by collision function,
  each repeated by the function's contact count, then concatenated by condim.
  `tests/test_scene.py` checks it against a real MJX forward pass.
  """
  from mujoco.mjx._src import collision_driver as cd  # pylint: disable=g-import-not-at-top

  by_condim: dict[int, list[np.ndarray]] = {}
  for key, pairs in cd._geom_groups(m).items():  # pylint: disable=protected-access
    ncon = cd._COLLISION_FUNC[key.types].ncon  # pylint: disable=protected-access
    geom = np.repeat(np.array([(g1, g2) for g1, g2, _ in pairs], np.int32), ncon, axis=0)
    by_condim.setdefault(key.condim, []).append(geom)
  rows = [g for k in sorted(by_condim) for g in by_condim[k]]
  return np.concatenate(rows) if rows else np.zeros((0, 2), np.int32)


def _classify_pairs(m: mujoco.MjModel, robot_geoms: set[int],
                    group_of_geom: dict[int, tuple[str, int]]):
  """Group and slot of each MJX contact row that touches the robot."""
  geom = contact_geoms(m)
  groups = np.array([""] * len(geom), dtype=object)
  slots = np.full((len(geom),), -1, np.int32)
  for i, (g1, g2) in enumerate(geom):
    other = g2 if g1 in robot_geoms else (g1 if g2 in robot_geoms else None)
    if other is not None and other in group_of_geom:
      groups[i], slots[i] = group_of_geom[other]
    elif other is not None and m.geom(other).name.startswith("box"):
      groups[i] = "box"
  return groups, slots
