"""The Car robot (envs/robots/car.py): MJX model against Safety-Gym's car.xml in C MuJoCo.

The MJX side is `robot_xml(CAR)` (wheel proxies, explicit condim-6 floor pairs) stepped
with `mjx.step` in float32; the C side is `robot_xml(CAR, reference=True)` (the original
geometry and implicit collisions) with `mujoco.mj_step` in float64. Both use MuJoCo's
default solver settings, so what differs is the robot model and float32.

Both start from the same rest pose: the reference car dropped from z 0.1 and settled
for 1 s in C MuJoCo. Starting at z 0.1 itself is a knife edge: the wheels and the rear
sphere touch the floor at distance exactly 0 in float64, but not in float32 (0.1 rounds
up by 1.5e-9), and that one difference in the first contact set moves C MuJoCo's own
trajectories by up to 0.2 m / 0.5 rad over 4 s. From the settled pose, moving the start
height by 1e-6 moves C MuJoCo by < 1e-3 (`blocks`: 0.028 m / 0.059 rad, MJX's figure),
and MJX in float64 matches C to 1e-3 except 0.012 m / 0.021 rad at the end of
`random`: what is left in float32 is rounding that the hops under bang-bang wheel
torques amplify.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.robots.car import CAR
from envs.robots.spec import robot_xml

T = 100  # env steps (4 s)
SUBSTEPS = 10
SETTLE = 250  # substeps (1 s) of the settling drop

# Per sequence: (max xy error [m], max yaw error [rad]) over T steps. Measured (float32
# MJX vs float64 C, from the settled pose): forward 0.001/0.001, reverse 0.000/0.000,
# pivot 0.003/0.018, spin 0.000/0.000, random 0.192/0.311, blocks 0.028/0.059. Bounds:
# about 3x, at least 0.01 m / 0.03 rad. Floor pairs with condim 3 instead of 6 give
# 0.051/0.055, 0.141/0.000, 0.019/0.084, 0.021/0.483, 0.142/0.370, 0.156/0.268 (C
# MuJoCo on that model: the same to 0.08 rad, so it is the model, not MJX). The env's
# solver cap of 4 Newton iterations gives 0.240/0.020, 0.118/0.000, 0.056/0.218,
# 0.013/0.079, 0.142/0.323, 0.073/0.138; 8 iterations give the default's figures.
BOUNDS = {"forward": (0.01, 0.03), "reverse": (0.01, 0.03), "pivot": (0.015, 0.06),
          "spin": (0.01, 0.03), "random": (0.5, 0.9), "blocks": (0.09, 0.18)}

# Max |MJX - C| of each observation part on MJX's states (measured: accelerometer
# 0.0017 m/s^2, median 8e-6; all others <= 1e-6), bounds about 10x. Condim 3 floor
# pairs: accelerometer max 0.67, median 0.26 (the contact forces differ); 4 solver
# iterations: max 4.3, p95 0.4.
SENSOR_BOUNDS = {"accelerometer": 0.02, "velocimeter": 1e-5, "gyro": 1e-5,
                 "magnetometer": 1e-5, "ballangvel_rear": 1e-5, "ballquat_rear": 1e-5}


def action_sequences() -> dict[str, np.ndarray]:
  """`name -> [T, 2]` actions (left, right), held for each env step."""
  rng = np.random.default_rng(0)
  hold = lambda a: np.tile(np.asarray(a, np.float64), (T, 1))
  return {"forward": hold([1, 1]), "reverse": hold([-1, -1]), "pivot": hold([1, 0]),
          "spin": hold([1, -1]), "random": rng.uniform(-1, 1, (T, 2)),
          "blocks": np.repeat(rng.choice([-1.0, 1.0], (T // 20, 2)), 20, axis=0)}


def settled_state(ref: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
  """`(qpos [nq], qvel [nv])` of the reference car at rest on the floor."""
  d = mujoco.MjData(ref)
  for _ in range(SETTLE):
    mujoco.mj_step(ref, d)
  return d.qpos.copy(), d.qvel.copy()


def c_obs(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
  """`[24]` observation from C MuJoCo's sensors, converted as `CAR.observe` does."""
  raw = np.concatenate([d.sensor(n).data for n, _ in CAR.sensor_layout])
  return np.asarray(CAR.observe(jnp.asarray(raw)))


def c_rollout(m: mujoco.MjModel, qpos0, qvel0, actions) -> dict[str, np.ndarray]:
  """C MuJoCo env steps (ctrl = action, 10 `mj_step`, `mj_forward`): `qpos [T, nq]`."""
  d = mujoco.MjData(m)
  d.qpos[:], d.qvel[:] = qpos0, qvel0
  qpos = []
  for a in actions:
    d.ctrl[:] = np.clip(a, -1, 1)
    for _ in range(SUBSTEPS):
      mujoco.mj_step(m, d)
    qpos.append(d.qpos.copy())
  return {"qpos": np.array(qpos)}


def mjx_rollout_fn(spec=CAR, options: str = ""):
  """Jitted `(qpos0 [nq], qvel0 [nv], actions [B, T, 2]) -> dict of [B, T, ...]`.

  Per env step: `qpos`, `qvel`, and `obs` = `spec.observe` of `mjx.forward`'s
  sensordata at the step's final state (how the env reads sensors).
  """
  mx = mjx.put_model(mujoco.MjModel.from_xml_string(robot_xml(spec, options=options)),
                     impl="jax")
  d0 = mjx.make_data(mx, impl="jax")

  def roll(qpos0, qvel0, actions):
    def env_step(d, a):
      d = d.replace(ctrl=jnp.clip(a, -1, 1))
      d, _ = jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), d, None, length=SUBSTEPS)
      obs = spec.observe(mjx.forward(mx, d).sensordata)
      return d, {"qpos": d.qpos, "qvel": d.qvel, "obs": obs}

    return jax.lax.scan(env_step, d0.replace(qpos=qpos0, qvel=qvel0), actions)[1]

  return jax.jit(jax.vmap(roll, in_axes=(None, None, 0)))


def yaw_of(qpos: np.ndarray) -> np.ndarray:
  return np.asarray(jax.vmap(lambda q: CAR.pose(q)[1])(jnp.asarray(qpos, jnp.float32)))


def errors(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
  """Max xy distance and max wrapped yaw difference of qpos `[T, nq]` paths."""
  dxy = np.linalg.norm(a[:, :2] - b[:, :2], axis=-1).max()
  dyaw = np.abs((yaw_of(a) - yaw_of(b) + np.pi) % (2 * np.pi) - np.pi).max()
  return float(dxy), float(dyaw)


@pytest.fixture(scope="module")
def runs():
  ref = mujoco.MjModel.from_xml_string(robot_xml(CAR, reference=True))
  qpos0, qvel0 = settled_state(ref)
  seqs = action_sequences()
  acts = np.stack(list(seqs.values()))
  out = jax.tree.map(np.asarray, mjx_rollout_fn()(
      jnp.asarray(qpos0, jnp.float32), jnp.asarray(qvel0, jnp.float32),
      jnp.asarray(acts, jnp.float32)))
  c = {n: c_rollout(ref, qpos0, qvel0, a) for n, a in seqs.items()}
  return ref, seqs, acts, out, c


def test_mjx_model_compiles_with_reference_masses_and_inertias():
  m = mujoco.MjModel.from_xml_string(robot_xml(CAR))
  ref = mujoco.MjModel.from_xml_string(robot_xml(CAR, reference=True))
  mjx.put_model(m, impl="jax")  # raises on unsupported collision pairs
  for attr in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_damping",
               "actuator_gear", "actuator_forcerange", "qpos0"):
    np.testing.assert_allclose(getattr(m, attr), getattr(ref, attr), atol=1e-12, err_msg=attr)
  assert abs(m.body_subtreemass[1] - 0.0304) < 1e-3  # spec §1: about 0.030 kg
  obj = mujoco.mjtObj
  for kind, n in ((obj.mjOBJ_JOINT, m.njnt), (obj.mjOBJ_ACTUATOR, m.nu),
                  (obj.mjOBJ_SENSOR, m.nsensor)):  # same names in the same order
    names = [mujoco.mj_id2name(m, kind, i) for i in range(n)]
    assert names == [mujoco.mj_id2name(ref, kind, i) for i in range(n)], names
  assert (m.nq, m.nv, m.nu, m.nsensordata) == (13, 11, CAR.action_size, 19)
  for g in CAR.collision_geoms:  # every name the scene pairs with objects exists
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) >= 0, g


def test_mjx_model_in_c_mujoco_equals_reference():
  """Proxies (massless, object pairs only) and explicit condim-6 floor pairs change
  nothing while only the floor is touched: C MuJoCo gives bitwise equal paths."""
  ref = mujoco.MjModel.from_xml_string(robot_xml(CAR, reference=True))
  m = mujoco.MjModel.from_xml_string(robot_xml(CAR))
  qpos0, qvel0 = settled_state(ref)
  for name in ("spin", "random"):
    a = action_sequences()[name][:50]
    np.testing.assert_array_equal(c_rollout(m, qpos0, qvel0, a)["qpos"],
                                  c_rollout(ref, qpos0, qvel0, a)["qpos"], err_msg=name)


@pytest.mark.slow  # MJX Car (the GPU path; C MuJoCo is the CPU default): ~40 s of tracing
def test_trajectories_match_c_mujoco(runs):
  _, seqs, _, out, c = runs
  for i, name in enumerate(seqs):
    dxy, dyaw = errors(out["qpos"][i], c[name]["qpos"])
    travel = np.linalg.norm(c[name]["qpos"][-1, :2] - c[name]["qpos"][0, :2])
    print(f"{name}: max xy {dxy:.4f} m, max yaw {dyaw:.4f} rad, C travel {travel:.3f} m")
    assert dxy < BOUNDS[name][0] and dyaw < BOUNDS[name][1], (name, dxy, dyaw)
  # The held sequences do drive: ~3 m straight ahead, turning in place.
  assert np.linalg.norm(c["forward"]["qpos"][-1, :2]) > 2.0
  assert np.linalg.norm(c["spin"]["qpos"][-1, :2]) < 0.1


@pytest.mark.slow  # MJX Car (the GPU path; C MuJoCo is the CPU default): ~40 s of tracing
def test_sensors_match_c_mujoco(runs):
  ref, _, acts, out, _ = runs
  d = mujoco.MjData(ref)
  diff = []
  for b in range(acts.shape[0]):
    for t in range(T):
      d.qpos[:], d.qvel[:], d.ctrl[:] = out["qpos"][b, t], out["qvel"][b, t], acts[b, t]
      mujoco.mj_forward(ref, d)
      diff.append(np.abs(c_obs(ref, d) - out["obs"][b, t]))
  diff = np.array(diff)
  lo = 0
  for name, size in CAR.sensor_layout:
    err = diff[:, lo:lo + size].max()
    print(f"{name}: max {err:.2g}, median {np.median(diff[:, lo:lo + size].max(1)):.2g}")
    assert err < SENSOR_BOUNDS[name], (name, err)
    lo += size


def test_observe_shape_and_quat_matrix():
  rng = np.random.default_rng(1)
  raw = rng.normal(size=19).astype(np.float32)
  q = raw[15:19] / np.linalg.norm(raw[15:19])
  obs = jax.jit(CAR.observe)(jnp.asarray(raw))
  assert obs.shape == (CAR.sensor_size,) == (24,) and obs.dtype == jnp.float32
  np.testing.assert_array_equal(np.asarray(obs[:15]), raw[:15])
  want = np.zeros(9)
  mujoco.mju_quat2Mat(want, q.astype(np.float64))  # row-major, as Safety-Gym flattens it
  np.testing.assert_allclose(np.asarray(obs[15:]), want, atol=1e-6)
  rot = np.asarray(obs[15:]).reshape(3, 3)
  np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-5)


def test_init_qpos_and_pose_round_trip():
  m = mujoco.MjModel.from_xml_string(robot_xml(CAR))
  qpos = CAR.init_qpos(m.qpos0, jnp.array([0.3, -0.4]), jnp.array(2.0))
  xy, yaw, rot = CAR.pose(qpos)
  np.testing.assert_allclose(np.asarray(xy), [0.3, -0.4], atol=1e-6)
  np.testing.assert_allclose(float(yaw), 2.0, atol=1e-5)
  np.testing.assert_allclose(np.asarray(rot), [[np.cos(2), -np.sin(2)], [np.sin(2), np.cos(2)]],
                             atol=1e-5)
  np.testing.assert_allclose(np.asarray(qpos[2:3]), [0.1], atol=1e-7)  # spawn height


def _geom_points(m: mujoco.MjModel, d: mujoco.MjData, names) -> np.ndarray:
  """`[P, 3]` world points bounding the named box and sphere geoms horizontally: box
  corners, and sphere centres moved by the radius horizontally away from the body
  origin."""
  origin = d.xpos[m.body("robot").id]
  pts = []
  for n in names:
    g = m.geom(n)
    c, r, s = d.geom_xpos[g.id], d.geom_xmat[g.id].reshape(3, 3), m.geom_size[g.id]
    if m.geom_type[g.id] == mujoco.mjtGeom.mjGEOM_BOX:
      signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
      pts.extend(c + (signs * s) @ r.T)
    else:  # sphere: its farthest point horizontally from the body origin
      h = (c - origin) * np.array([1, 1, 0])
      pts.append(c + s[0] * h / max(np.linalg.norm(h), 1e-9))
  return np.array(pts)


def test_radius_and_reach_margin_bound_the_collision_geoms():
  """Over saturating drives in C MuJoCo (the MJX model, whose floor contacts equal the
  reference's): collision-geom points stay within `radius` of the body origin
  horizontally, and move less than `reach_margin` per env step (measured 0.044 m)."""
  m = mujoco.MjModel.from_xml_string(robot_xml(CAR))
  d = mujoco.MjData(m)
  rng = np.random.default_rng(2)
  acts = np.concatenate([np.repeat(rng.choice([-1.0, 1.0], (10, 2)), 25, axis=0),
                         rng.choice([-1.0, 1.0], (100, 2))])
  mujoco.mj_forward(m, d)
  prev, far, move = _geom_points(m, d, CAR.collision_geoms), 0.0, 0.0
  for a in acts:
    d.ctrl[:] = a
    for _ in range(SUBSTEPS):
      mujoco.mj_step(m, d)
    pts = _geom_points(m, d, CAR.collision_geoms)
    far = max(far, np.linalg.norm((pts - d.xpos[1])[:, :2], axis=-1).max())
    move = max(move, np.linalg.norm((pts - prev)[:, :2], axis=-1).max())
    prev = pts
  print(f"max horizontal reach {far:.4f} m, max point move per env step {move:.4f} m")
  assert far <= CAR.radius
  assert 0.02 < move < CAR.reach_margin / 2


# Object shapes as the MJX scene builds them (envs/scene.py): vase / gremlin / Push box
# boxes, pillar capsules (r 0.2, straight part z in [-0.15, 0.55]), button spheres.
OBJECTS = {"box": ('type="box" size=".1 .1 .1"', 0.1, 0.1),
           "capsule": ('type="capsule" size=".2 .35"', 0.2, 0.2),
           "sphere": ('type="sphere" size=".1"', 0.1, 0.1)}  # (geom, z, radius)


def test_wheel_proxy_matches_the_wheel_against_objects():
  """Against upright boxes and vertical capsules the box proxy's distance is the wheel
  cylinder's (both depend only on the horizontal cross-section, a 0.05 x 0.1 rectangle;
  measured 6e-7, C MuJoCo's CCD tolerance); against button spheres the proxy's corners
  reach up to 0.009 m further (measured)."""
  bodies = "".join(f'<body name="ob_{k}" mocap="true" pos="9 9 {z}"><geom name="ob_{k}" {g}/>'
                   "</body>" for k, (g, z, _) in OBJECTS.items())
  pairs = "".join(f'<pair geom1="{g}" geom2="ob_{k}" condim="3"/>'
                  for g in CAR.collision_geoms for k in OBJECTS)
  m = mujoco.MjModel.from_xml_string(robot_xml(CAR, extra_bodies=bodies, extra_pairs=pairs))
  mjx.put_model(m, impl="jax")  # every collision geom x object pair is supported
  ref = mujoco.MjModel.from_xml_string(robot_xml(CAR, reference=True, extra_bodies=bodies))
  dm, dr = mujoco.MjData(m), mujoco.MjData(ref)
  geom = lambda mod, n: mujoco.mj_name2id(mod, mujoco.mjtObj.mjOBJ_GEOM, n)
  rng = np.random.default_rng(0)
  fromto = np.zeros(6)
  for k, (_, z, size) in OBJECTS.items():
    worst = 0.0
    for _ in range(100):  # object around the right wheel (centre (0.13, 0.1) in the body)
      ang, yaw = rng.uniform(-np.pi, np.pi, 2)
      r = 0.05 + size * (rng.uniform(1, np.sqrt(2)) if k == "box" else 1) + rng.uniform(-0.01, 0.05)
      for mod, d in ((m, dm), (ref, dr)):
        i = mod.body(f"ob_{k}").mocapid[0]
        d.mocap_pos[i] = [0.13 + r * np.cos(ang), 0.1 + r * np.sin(ang), z]
        d.mocap_quat[i] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        mujoco.mj_kinematics(mod, d)
      proxy = mujoco.mj_geomDistance(m, dm, geom(m, "right_proxy"), geom(m, f"ob_{k}"), 0.2,
                                     fromto)
      wheel = mujoco.mj_geomDistance(ref, dr, geom(ref, "right"), geom(ref, f"ob_{k}"), 0.2,
                                     fromto)
      if min(proxy, wheel) < 0.03:  # near contact
        worst = max(worst, abs(proxy - wheel))
    print(f"{k}: max |proxy - wheel| distance {worst:.2g} m")
    assert worst < (0.012 if k == "sphere" else 1e-4), (k, worst)  # C CCD tol 1e-6
