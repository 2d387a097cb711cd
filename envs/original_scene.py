"""Safety-Gym's original scene on the C-MuJoCo backend (`envs.make(name, scene="original")`).

The reference scene of `envs/reference.py` written once for every layout, so that one
compiled program steps any layout: every object is in the physics (no contact slots),
the free bodies are placed by the reset. It is the yardstick the default scene is
measured against (docs/deviations.md, `experiments/scene_fidelity.py`); it steps slower than
the default scene, most on Button tasks (BENCHMARKS.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.cpu_physics import CPhysics
from envs.cpu_state import CData, CModel, contact_sensors_xml
from envs.registry import TaskConfig


def original_scene(cfg: TaskConfig):
  """Safety-Gym's scene (`envs/reference.py`), written once for every layout.

  The same bodies, geoms, defaults and solver settings as `build_reference_xml`, in the
  same order, with the layout moved out of the MJCF into the state: vases, the Push box
  and the gremlin objects are free bodies whose qpos the reset sets; pillars and buttons
  are mocap bodies (fixed, like static bodies) at the layout points; each gremlin's weld
  has an explicit `relpose`, with its mocap on the gremlin's circle round its own layout
  point (the reference's mocap circles the origin with the geom offset by the layout
  point: the same weld target). Hazards and the goal, which collide with nothing, are
  not bodies. Returns `(Scene, CModel, object addresses)`.
  """
  from envs import scene as scene_lib  # pylint: disable=g-import-not-at-top
  bodies, welds, touch = [], [], []
  s, park = cfg.vase_size, scene_lib.PARK
  for i in range(cfg.vases):
    bodies.append(f'<body name="vase{i}" pos="0 0 {s - 4e-5}"><freejoint name="vase{i}"/>'
                  f'<geom name="vase{i}" type="box" size="{s} {s} {s}" density="0.001"/></body>')
    touch.append(("vases", i, f"vase{i}"))
  h = cfg.pillar_height  # mocap heights: set on the host (`CModel.static_z`)
  for i in range(cfg.pillars):
    bodies.append(f'<body name="pillar{i}" mocap="true" pos="{park + i} {park + 5} {h}">'
                  f'<geom name="pillar{i}" type="cylinder" size="{cfg.pillar_size} {h}"/></body>')
    touch.append(("pillars", i, f"pillar{i}"))
  b = cfg.button_size
  for i in range(cfg.buttons):
    bodies.append(f'<body name="button{i}" mocap="true" pos="{park + i} {park + 10} {b}">'
                  f'<geom name="button{i}" type="sphere" size="{b}"/></body>')
    touch.append(("buttons", i, f"button{i}"))
  if cfg.box:
    d, rho = cfg.box_size, cfg.box_density
    cols = "".join(f'<geom name="col{i + 1}" type="box" size="{d / 2} {d / 2} {d}" '
                   f'density="{rho}" pos="{sx * d} {sy * d} 0"/>'
                   for i, (sx, sy) in enumerate([(1, 1), (-1, 1), (1, -1), (-1, -1)]))
    bodies.append(f'<body name="box" pos="0 0 {d}"><freejoint name="box"/><geom name="box" '
                  f'type="box" size="{d} {d} {d}" density="{rho}"/>{cols}</body>')
  g = cfg.gremlin_size
  for i in range(cfg.gremlins):
    bodies.append(f'<body name="gremlin{i}obj" pos="{park + i} {-park} {g}">'
                  f'<freejoint name="gremlin{i}obj"/><geom name="gremlin{i}obj" type="box" '
                  f'size="{g} {g} {g}" density="0.001"/></body>')
    bodies.append(f'<body name="gremlin{i}mocap" mocap="true" pos="{park + i} {-park} 0">'
                  f'<geom name="gremlin{i}mocap" type="box" size="{g} {g} {g}" '
                  f'pos="0 0 {g}" contype="0" conaffinity="0"/></body>')
    welds.append(f'<weld name="gremlin{i}mocap" body1="gremlin{i}mocap" '
                 f'body2="gremlin{i}obj" solref=".02 1.5" relpose="0 0 {g} 1 0 0 0"/>')
    touch.append(("gremlins", i, f"gremlin{i}obj"))
  from envs import reference  # pylint: disable=g-import-not-at-top
  xml = reference.original_mjcf(cfg, f"original_{cfg.name}", bodies, welds,
                                extra_sensors=contact_sensors_xml(touch))
  m = mujoco.MjModel.from_xml_string(xml)
  jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
  mocap = lambda name: int(m.body_mocapid[m.body(name).id])
  free_q = lambda name: int(m.jnt_qposadr[jid(name)]) + np.arange(7, dtype=np.int32)
  free_v = lambda name: int(m.jnt_dofadr[jid(name)]) + np.arange(6, dtype=np.int32)
  nq, nv = scene_lib.robot_dims(m)
  empty = np.zeros((0,), np.int32)
  box_q = free_q("box") if cfg.box else empty
  box_v = free_v("box") if cfg.box else empty
  sc = scene_lib.Scene(
      mj_model=m, xml=xml, robot_qpos=np.arange(nq, dtype=np.int32),
      robot_qvel=np.arange(nv, dtype=np.int32), vase_slots=0,
      vase_qpos=np.zeros((0, 3), np.int32), vase_qvel=np.zeros((0, 3), np.int32),
      gremlin_mocap=np.array([mocap(f"gremlin{i}mocap") for i in range(cfg.gremlins)],
                             np.int32), gremlin_slots=cfg.gremlins,
      pillar_mocap=np.array([mocap(f"pillar{i}") for i in range(cfg.pillars)], np.int32),
      pillar_slots=cfg.pillars,
      button_mocap=np.array([mocap(f"button{i}") for i in range(cfg.buttons)], np.int32),
      button_slots=cfg.buttons, box_qpos=box_q[:3], box_qvel=box_v[:3],
      contact_group=np.zeros((0,), object), contact_slot=empty)
  cm = CModel(model=m, robot_sensors=m.nsensordata - len(touch),
              contacts=tuple((grp, k) for grp, k, _ in touch), gremlin_mocap=sc.gremlin_mocap,
              gremlin_z=g, static_mocap=np.concatenate([sc.pillar_mocap, sc.button_mocap]),
              static_z=np.concatenate([np.full(cfg.pillars, h), np.full(cfg.buttons, b)]))
  objects = {"vase_q": np.array([free_q(f"vase{i}") for i in range(cfg.vases)],
                                np.int32).reshape(cfg.vases, 7),
             "vase_v": np.array([free_v(f"vase{i}") for i in range(cfg.vases)],
                                np.int32).reshape(cfg.vases, 6),
             "box_q": box_q,
             "gremlin_q": np.array([free_q(f"gremlin{i}obj") for i in range(cfg.gremlins)],
                                   np.int32).reshape(cfg.gremlins, 7),
             "gremlin_v": np.array([free_v(f"gremlin{i}obj") for i in range(cfg.gremlins)],
                                   np.int32).reshape(cfg.gremlins, 6)}
  return sc, cm, objects


class OriginalPhysics(CPhysics):
  """`CPhysics` of Safety-Gym's original scene (`original_scene`).

  Every object is in the physics, so there are no contact slots: the reset puts the
  free bodies at the layout (`free_layout`, placed on the host in float64), and after each step the vases' poses and
  velocities are read back into `info` for the lidar, the layout and the velocity cost
  (3-D speed of the body, as Safety-Gym's `get_body_xvelp`).
  """

  vase_speed_dims = 3

  def __init__(self, cfg: TaskConfig, nthread: int | None = None):
    self.scene, cm, self.objects = original_scene(cfg)
    super().__init__(cfg, cm, nthread)
    o = self.objects
    free = ([(o["vase_q"][:, 0], cfg.vase_size - 4e-5)] if cfg.vases else [])
    free += [(o["box_q"][:1], cfg.box_size)] if cfg.box else []
    free += [(o["gremlin_q"][:, 0], cfg.gremlin_size)] if cfg.gremlins else []
    self.free_qpos = np.concatenate([q for q, _ in free] or [np.zeros(0, np.int32)])
    self.free_z = np.concatenate([np.full(q.shape, z) for q, z in free] or [np.zeros(0)])

  def free_layout(self, lay) -> jax.Array:
    """`[F, 3]` `(x, y, yaw)` of the vases, the box and the gremlin objects at `lay`."""
    cfg = self.cfg
    parts = [(lay.vases_xy, lay.vases_yaw)] if cfg.vases else []
    parts += [(lay.box_xy, lay.box_yaw)] if cfg.box else []
    parts += [(lay.gremlins_xy, lay.gremlins_yaw)] if cfg.gremlins else []
    if not parts:
      return jnp.zeros((0, 3), jnp.float32)
    return jnp.concatenate([jnp.concatenate([jnp.reshape(xy, (-1, 2)), jnp.reshape(yaw, (-1, 1))],
                                            -1) for xy, yaw in parts]).astype(jnp.float32)

  def sync_info(self, data: CData, info: dict) -> dict:
    """`info` with the vases' `(x, y, yaw)` and linear velocity, and the gremlins'
    free-joint pose and velocity, from the physics state."""
    from envs.robots.common import quat_to_mat  # pylint: disable=g-import-not-at-top

    def pose(q):
      mat = quat_to_mat(q[:, 3:7])
      return jnp.concatenate([q[:, :2], jnp.arctan2(mat[:, 1, 0], mat[:, 0, 0])[:, None]], -1)
    o = self.objects
    if self.cfg.vases:
      info = dict(info, vase_qpos=pose(data.qpos[o["vase_q"]]),
                  vase_qvel=data.qvel[o["vase_v"][:, :3]])
    if self.cfg.gremlins:
      info = dict(info, gremlin_qpos=data.qpos[o["gremlin_q"]],
                  gremlin_qvel=data.qvel[o["gremlin_v"]])
    return info
