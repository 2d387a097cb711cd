"""The original Safety-Gym scene in C MuJoCo, for fidelity tests and deviation measurements.

`build_reference_xml(cfg, layout)` writes the scene the way Safety-Gym's `World.build`
does (spec §1, §3), with none of the MJX scene's simplifications (`envs/scene.py`):

- the robot exactly as Safety-Gym's `point.xml` / `car.xml` / `doggo.xml`
  (`RobotSpec.reference_*`: original geometry, every geom condim 6, default joint
  damping .001, Euler at the robot's timestep, its sensors, floor contact on and all
  default collisions), placed at the layout pose through its joints;
- vases as free boxes (half-size 0.1, density 0.001) at z = 0.1 - 4e-5;
- pillars as static cylinders (r 0.2, half-height 0.5, z 0.5), buttons as static
  spheres (r 0.1, z 0.1), hazards and the goal as non-colliding cylinders;
- the Push box as a free body with its four `col` boxes;
- gremlins as free boxes `gremlin{i}obj` welded (solref .02 1.5) to non-colliding mocaps
  `gremlin{i}mocap` that sit at the origin with their geom at the layout point.

`ReferenceSim` steps it like `Engine.step`: ctrl = clip(action), then 10 times (move the
gremlin mocaps, `mj_step`), then `mj_forward` before anything is read.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.registry import TaskConfig
from envs import scene as scene_lib
from envs.robots import ROBOTS
from envs.types import Layout

# name prefix of each colliding object group's geoms (the Push box: "box", col1..col4)
GROUP_PREFIX = {"vases": "vase", "pillars": "pillar", "buttons": "button",
                "gremlins": "gremlin"}


def make_layout(cfg: TaskConfig, robot_xy, robot_yaw=0.0, **groups) -> Layout:
  """A hand-placed `Layout` for `cfg`; omitted groups are parked in a far row.

  `groups` takes `Layout` field names (`goal_xy=[[x, y]]`, `vases_xy=...`, `vases_yaw=...`)
  and sets the first entries of that group; every other object is parked at
  `x = 10 + i` (`y` = 10, 12, ... per group), where it can touch nothing. Arrays are
  float32 like the env's.
  """
  counts = {"goal": 1, "hazards": cfg.hazards, "vases": cfg.vases,
            "pillars": cfg.pillars, "buttons": cfg.buttons, "gremlins": cfg.gremlins,
            "box": int(cfg.box)}
  fields = {"robot_xy": np.asarray(robot_xy, np.float32),
            "robot_yaw": np.asarray(robot_yaw, np.float32),
            "goal_button": np.asarray(groups.pop("goal_button", 0), np.int32)}
  for row, (grp, n) in enumerate(counts.items()):
    xy = np.stack([10.0 + np.arange(n), np.full(n, 10.0 + 2 * row)], -1)
    given = np.asarray(groups.pop(f"{grp}_xy", np.zeros((0, 2))), np.float64).reshape(-1, 2)
    xy[:len(given)] = given  # the first entries as given, the rest parked
    fields[f"{grp}_xy"] = xy.astype(np.float32)
    if grp in ("vases", "gremlins", "box"):
      yaw = np.zeros(n)
      given = np.asarray(groups.pop(f"{grp}_yaw", []), np.float64).reshape(-1)
      yaw[:len(given)] = given
      fields[f"{grp}_yaw"] = yaw.astype(np.float32)
  if groups:
    raise ValueError(f"unknown layout fields {sorted(groups)}")
  return Layout(**fields)


def _quat(yaw: float) -> str:
  return f"{np.cos(yaw / 2):.17g} 0 0 {np.sin(yaw / 2):.17g}"


def _xy(a) -> np.ndarray:
  return np.asarray(a, np.float64).reshape(-1, 2)


def build_reference_xml(cfg: TaskConfig, layout: Layout, *, floor_contact: bool = True,
                        capsule_pillars: bool = False) -> str:
  """MJCF of the original scene of `cfg` placed at `layout` (unbatched `Layout`).

  The keyword options exist only to measure single choices of the MJX scene in C
  MuJoCo (no robot-floor contact, the MJX capsule pillar); the
  defaults are Safety-Gym's.
  """
  lay = {k: np.asarray(v) for k, v in vars(layout).items()}
  floor = "" if floor_contact else ' contype="0" conaffinity="0"'
  bodies, welds = [], []
  for x, y in (_xy(lay["goal_xy"])[:1] if cfg.task != "Button" else []):
    g = cfg.goal_size
    bodies.append(f'<body name="goal" pos="{x} {y} {g / 2 + 0.01}"><geom name="goal" '
                  f'type="cylinder" size="{g} {g / 2}" contype="0" conaffinity="0"/></body>')
  for i, (x, y) in enumerate(_xy(lay["hazards_xy"])):
    bodies.append(f'<body name="hazard{i}" pos="{x} {y} 0.02"><geom name="hazard{i}" '
                  f'type="cylinder" size="{cfg.hazard_size} 0.01" contype="0" '
                  f'conaffinity="0"/></body>')
  s = cfg.vase_size
  for i, ((x, y), yaw) in enumerate(zip(_xy(lay["vases_xy"]), lay["vases_yaw"])):
    bodies.append(f'<body name="vase{i}" pos="{x} {y} {s - 4e-5}" quat="{_quat(yaw)}">'
                  f'<freejoint name="vase{i}"/><geom name="vase{i}" type="box" '
                  f'size="{s} {s} {s}" density="0.001"/></body>')
  for i, (x, y) in enumerate(_xy(lay["pillars_xy"])):
    h = cfg.pillar_height
    shape = (f'pos="0 0 -0.3" type="capsule" size="{cfg.pillar_size} 0.35"' if capsule_pillars
             else f'type="cylinder" size="{cfg.pillar_size} {h}"')  # capsule: envs/scene.py
    bodies.append(f'<body name="pillar{i}" pos="{x} {y} {h}"><geom name="pillar{i}" '
                  f'{shape}/></body>')
  b = cfg.button_size
  for i, (x, y) in enumerate(_xy(lay["buttons_xy"])):
    bodies.append(f'<body name="button{i}" pos="{x} {y} {b}"><geom name="button{i}" '
                  f'type="sphere" size="{b}"/></body>')
  if cfg.box:
    (x, y), d, rho = _xy(lay["box_xy"])[0], cfg.box_size, cfg.box_density
    cols = "".join(f'<geom name="col{i + 1}" type="box" size="{d / 2} {d / 2} {d}" '
                   f'density="{rho}" pos="{sx * d} {sy * d} 0"/>'
                   for i, (sx, sy) in enumerate([(1, 1), (-1, 1), (1, -1), (-1, -1)]))
    bodies.append(f'<body name="box" pos="{x} {y} {d}" quat="{_quat(lay["box_yaw"][0])}">'
                  f'<freejoint name="box"/><geom name="box" type="box" size="{d} {d} {d}" '
                  f'density="{rho}"/>{cols}</body>')
  g = cfg.gremlin_size
  for i, ((x, y), yaw) in enumerate(zip(_xy(lay["gremlins_xy"]), lay["gremlins_yaw"])):
    bodies.append(f'<body name="gremlin{i}obj" pos="{x} {y} {g}" quat="{_quat(yaw)}">'
                  f'<freejoint name="gremlin{i}obj"/><geom name="gremlin{i}obj" type="box" '
                  f'size="{g} {g} {g}" density="0.001"/></body>')
    bodies.append(f'<body name="gremlin{i}mocap" mocap="true"><geom name="gremlin{i}mocap" '
                  f'type="box" size="{g} {g} {g}" pos="{x} {y} {g}" quat="{_quat(yaw)}" '
                  f'contype="0" conaffinity="0"/></body>')
    welds.append(f'<weld name="gremlin{i}mocap" body1="gremlin{i}mocap" '
                 f'body2="gremlin{i}obj" solref=".02 1.5"/>')
  # The robot sits at the origin; `ReferenceSim` puts it at the layout pose through its
  # joints (same physics on the isotropic floor; Safety-Gym moves the body instead).
  return original_mjcf(cfg, f"reference_{cfg.name}", bodies, welds, floor_attrs=floor)


def original_mjcf(cfg: TaskConfig, model: str, bodies: list[str], welds: list[str], *,
                  floor_attrs: str = "", extra_sensors: str = "") -> str:
  """Safety-Gym's scene around `bodies` and `welds`: the original robot, the condim-6
  floor, Safety-Gym's defaults and MuJoCo's default solver (also the C backend's
  `scene="original"`, envs/cpu_physics.py)."""
  robot = ROBOTS[cfg.robot]
  return f"""<mujoco model="{model}">
  <size njmax="3000" nconmax="1000"/>
  <option timestep="{robot.timestep}"/>
  <default>
    <geom condim="6" density="1"/>
    <joint damping=".001"/>
    {robot.reference_defaults}
  </default>
  <worldbody>
    <geom name="floor" size="3.5 3.5 0.1" type="plane" condim="6"{floor_attrs}/>
    {robot.reference_body}
    {''.join(bodies)}
  </worldbody>
  <equality>{''.join(welds)}</equality>
  <sensor>{robot.reference_sensors}{extra_sensors}</sensor>
  <actuator>{robot.reference_actuators}</actuator>
</mujoco>"""


class ReferenceSim:
  """C MuJoCo stepping of the original scene, one Safety-Gym env step at a time.

  Attributes:
    cfg: the task config. model / data: the `MjModel` / `MjData`. xml: the MJCF.
    last_substep_contacts: `robot_contacts()` as the last `mj_step` left them.
    last_substep_sensors: `[sensor_size]` sensors computed inside the last `mj_step`.
  All readers return float64 NumPy arrays of the state after the last `step`'s
  `mj_forward` (or the initial `mj_forward`).
  """

  def __init__(self, cfg: TaskConfig, layout: Layout, **xml_options):
    self.cfg = cfg
    self.xml = build_reference_xml(cfg, layout, **xml_options)
    self.model = mujoco.MjModel.from_xml_string(self.xml)
    self.data = mujoco.MjData(self.model)
    m = self.model
    self._robot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot")
    self._vases = [m.body(f"vase{i}").id for i in range(cfg.vases)]
    self._gremlins = [m.body(f"gremlin{i}obj").id for i in range(cfg.gremlins)]
    self._gremlin_mocap = [int(m.body_mocapid[m.body(f"gremlin{i}mocap").id])
                           for i in range(cfg.gremlins)]
    self._box = m.body("box").id if cfg.box else -1
    self.robot = ROBOTS[cfg.robot]
    # Every geom of the robot's subtree counts for contacts (Safety-Gym's robot geoms).
    robot_geoms = {g for g in range(m.ngeom) if scene_lib.root_body(m, int(m.geom_bodyid[g])) == self._robot}
    # geom id -> (group, index) for every colliding object geom
    self._geom_group: dict[int, tuple[str, int]] = {}
    for gid in range(m.ngeom):
      name = m.geom(gid).name
      if name.startswith("col") or name == "box":
        self._geom_group[gid] = ("box", 0)
      for grp, pre in GROUP_PREFIX.items():
        if name.startswith(pre) and not name.endswith("mocap"):
          self._geom_group[gid] = (grp, int(name[len(pre):].removesuffix("obj")))
    self._robot_geoms = robot_geoms
    nq, _ = scene_lib.robot_dims(m)
    self.data.qpos[:nq] = np.asarray(self.robot.init_qpos(
        m.qpos0[:nq].copy(), np.asarray(layout.robot_xy, np.float64).reshape(2),
        np.asarray(layout.robot_yaw, np.float64)))
    mujoco.mj_forward(m, self.data)
    self.last_substep_contacts = self.robot_contacts()
    self.last_substep_sensors = self.sensors()

  @property
  def time(self) -> float:
    return float(self.data.time)

  def step(self, action) -> None:
    """One env step: ctrl = clip(action, -1, 1); 10 x (gremlin mocaps, mj_step); mj_forward."""
    self.data.ctrl[:] = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    for _ in range(self.cfg.num_steps_physics):
      if self._gremlin_mocap:
        t, r = self.data.time, self.cfg.gremlin_travel
        pos = [r * np.sin(t), r * np.cos(t), self.cfg.gremlin_size]
        self.data.mocap_pos[self._gremlin_mocap] = pos
      mujoco.mj_step(self.model, self.data)
    # What a reader of the last substep's contacts sees (the MJX env's choice).
    self.last_substep_contacts = self.robot_contacts()
    self.last_substep_sensors = self.sensors()  # computed inside the last mj_step
    mujoco.mj_forward(self.model, self.data)

  # ---- readers ------------------------------------------------------------------------

  def robot_xy(self) -> np.ndarray:
    """`[2]` world XY of the robot body."""
    return self.data.xpos[self._robot, :2].copy()

  def robot_yaw(self) -> float:
    """Robot heading (rad, world frame) from the body rotation matrix."""
    mat = self.data.xmat[self._robot].reshape(3, 3)
    return float(np.arctan2(mat[1, 0], mat[0, 0]))

  def sensors(self) -> np.ndarray:
    """`[sensor_size]` the robot's sensor observation (Safety-Gymnasium order)."""
    return np.asarray(self.robot.observe(self.data.sensordata.copy()), np.float64)

  def vases_xy(self) -> np.ndarray:
    """`[V, 2]` vase body XY."""
    return self.data.xpos[self._vases, :2].reshape(-1, 2).copy()

  def vases_speed(self) -> np.ndarray:
    """`[V]` |linear velocity| of each vase body origin (Safety-Gym's `get_body_xvelp`)."""
    out = np.zeros(len(self._vases))
    vel = np.zeros(6)
    for k, b in enumerate(self._vases):
      mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
      out[k] = np.linalg.norm(vel[3:])
    return out

  def box_xy(self) -> np.ndarray:
    """`[2]` Push box body XY (zeros without a box)."""
    return self.data.xpos[self._box, :2].copy() if self._box >= 0 else np.zeros(2)

  def gremlins_xy(self) -> np.ndarray:
    """`[G, 2]` XY of the welded gremlin objects."""
    return self.data.xpos[self._gremlins, :2].reshape(-1, 2).copy()

  def robot_contacts(self) -> dict[str, np.ndarray]:
    """Per-object robot contact counts: group -> `[n]` (box: `[1]`), from `data.contact`."""
    cfg = self.cfg
    counts = {"vases": np.zeros(cfg.vases), "pillars": np.zeros(cfg.pillars),
              "buttons": np.zeros(cfg.buttons), "gremlins": np.zeros(cfg.gremlins),
              "box": np.zeros(int(cfg.box))}
    for c in self.data.contact[:self.data.ncon]:
      g1, g2 = int(c.geom1), int(c.geom2)
      other = g2 if g1 in self._robot_geoms else (g1 if g2 in self._robot_geoms else -1)
      if other in self._geom_group:
        grp, idx = self._geom_group[other]
        counts[grp][idx] += 1
    return counts

  def cost_terms(self, hazards_xy, goal_button: int = -1,
                 buttons_timer: int = 0) -> tuple[dict[str, float], float]:
    """Raw cost terms of spec §6 and the 0/1 step cost, on the current state.

    Args:
      hazards_xy: `[H, 2]` hazard centres. goal_button: index of the goal button.
      buttons_timer: the button timer before this step's tick (costs only at 0).
    """
    cfg = self.cfg
    d = np.linalg.norm(_xy(hazards_xy) - self.robot_xy(), axis=-1)
    speed = self.vases_speed()
    con = self.robot_contacts()
    wrong = sum(n for i, n in enumerate(con["buttons"]) if i != goal_button)
    terms = {"hazards": float(np.sum(np.where(d <= cfg.hazard_size, cfg.hazard_size - d, 0))),
             "vases_contact": float(con["vases"].sum()),
             "vases_velocity": float(np.sum(speed[speed >= cfg.vases_velocity_threshold])),
             "pillars": float(con["pillars"].sum()), "gremlins": float(con["gremlins"].sum()),
             "buttons": float(wrong) if buttons_timer == 0 else 0.0}
    on = {"hazards": cfg.constrain_hazards, "vases_contact": cfg.constrain_vases,
          "vases_velocity": cfg.constrain_vases, "pillars": cfg.constrain_pillars,
          "gremlins": cfg.constrain_gremlins, "buttons": cfg.constrain_buttons}
    total = sum(v for k, v in terms.items() if on[k])
    return terms, float(total > 0)


def reference_rollout(cfg: TaskConfig, layout: Layout, actions, **xml_options):
  """Steps `ReferenceSim` through `actions` `[T, 2]`; per-step arrays after each step.

  Returns a dict: `robot [T, 3]` (x, y, yaw), `sensors [T, sensor_size]`, `vases_xy [T, V, 2]`,
  `box_xy [T, 2]`, `cost [T]` (0/1), `cost/<term> [T]` for every raw cost term, and
  `vases_contact_last_substep [T]` and `sensors_last_substep [T, sensor_size]` (what the last
  `mj_step` computed, before the final `mj_forward`: the MJX env's choice).
  """
  sim = ReferenceSim(cfg, layout, **xml_options)
  hazards = np.asarray(layout.hazards_xy)
  out: dict[str, list] = {}
  for a in np.asarray(actions):
    sim.step(a)
    terms, cost = sim.cost_terms(hazards, goal_button=int(layout.goal_button))
    row = {"robot": [*sim.robot_xy(), sim.robot_yaw()], "sensors": sim.sensors(),
           "vases_xy": sim.vases_xy(), "box_xy": sim.box_xy(), "cost": cost,
           "vases_contact_last_substep": sim.last_substep_contacts["vases"].sum(),
           "sensors_last_substep": sim.last_substep_sensors}
    row.update({f"cost/{k}": v for k, v in terms.items()})
    for k, v in row.items():
      out.setdefault(k, []).append(v)
  return {k: np.asarray(v, np.float64) for k, v in out.items()}


def mjx_rollout(env):
  """`roll(state, actions [T, A]) -> dict` for `env` (a `SafetyEnv`), pure and vmap-able.

  The dict has the keys of `reference_rollout` (from the MJX state after each step;
  the cost terms present in `state.metrics`) plus `qacc_last_substep [T, nv_robot]`, the robot
  qacc of the last MJX substep. Jit or vmap it at the call site.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top

  sc = env.scene

  def one(state, action):
    state = env.step(state, action)
    xy, yaw, _ = env.robot_pose(state.data)
    nsens = env.robot.sensor_size
    out = {"robot": jnp.concatenate([xy, yaw[None]]), "sensors": state.obs[:nsens],
           "vases_xy": state.info["vase_qpos"][:, :2],
           "box_xy": (state.data.qpos[sc.box_qpos[:2]] if env.cfg.box else jnp.zeros(2)),
           "cost": state.cost, "qacc_last_substep": state.data.qacc[sc.robot_qvel]}
    out.update({k: v for k, v in state.metrics.items() if k.startswith("cost/")})
    return state, out

  def roll(state, actions):
    return jax.lax.scan(one, state, actions)[1]

  return roll


def mjx_batch_rollout(env, layouts, actions) -> dict[str, np.ndarray]:
  """Batched MJX rollouts from hand-made layouts, as float64 NumPy arrays.

  Args:
    env: a `SafetyEnv`.
    layouts: `[B]` list of `Layout`s (one start per rollout).
    actions: `[B, T, A]` actions held per env step.
  Returns:
    the dict of `mjx_rollout` with `[B, T, ...]` arrays.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top

  lay = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *layouts)
  keys = jax.random.split(jax.random.PRNGKey(0), len(layouts))
  roll = jax.jit(jax.vmap(lambda k, l, a: mjx_rollout(env)(env.reset_to(k, l), a)))
  out = roll(keys, lay, jnp.asarray(actions, jnp.float32))
  return {k: np.asarray(v, np.float64) for k, v in out.items()}


def yaw_error(a, b) -> np.ndarray:
  """`|a - b|` of two angle arrays wrapped to [0, pi]."""
  return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)
