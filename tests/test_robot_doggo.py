"""The Doggo robot (envs/robots/doggo.py): MJX model against Safety-Gym's doggo.xml in C MuJoCo.

Three models are compared. `robot_xml(DOGGO, reference=True)` is the original: cylinder
torso, implicit condim-6 contacts, stepped with `mujoco.mj_step` in float64.
`robot_xml(DOGGO)` is the MJX model: torso proxies and explicit pairs. It is stepped in
C MuJoCo (to test the contact set) and with `mjx.step` in float32. Every run starts from
the spawn pose (z 0.22, all hinges at 0; the robot drops 0.038 m onto its feet), uses
MuJoCo's default solver settings and 10 substeps per env step.

The Doggo is chaotic: in C MuJoCo, moving the start height by 1e-7 moves the torso by
0.03-0.24 m after 5 s of random actions. So short horizons get tight bounds and 3 s
horizons loose ones. Measured, float32 MJX vs C:

- With MJX's own plane-capsule contact frames (the default), steep shins get another
  friction pyramid. Within 0.5 s of random actions the torso differs by up to
  0.079 m / 0.23 rad (median 0.015 m). Within 3 s it differs by 0.07-0.23 m /
  0.33-0.88 rad.
- With C's frames (`set_c_plane_capsule_frames(True)`), the error within 0.5 s is at
  most 0.0016 m / 0.002 rad (float32 rounding), and within 3 s 0.01-0.16 m /
  0.05-0.46 rad.
- Standing (zero action) differs by < 1e-6 m either way.
- Condim 3 floor pairs (not used) give 0.01 m median / 0.027 m max xy and 0.24 rad max
  yaw within 0.5 s, even with C's frames.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.robots import doggo
from envs.robots.doggo import DOGGO, DOGGO_HALF
from envs.robots.spec import robot_xml

T = 30  # env steps (3 s)
SUBSTEPS = 10
SHORT = 5  # env steps (0.5 s)
NAMES = ("zero", "sine") + tuple(f"random{s}" for s in range(6))

# Max (xy [m], height [m], yaw [rad]) differences over the first SHORT and all T steps,
# over the non-zero sequences (measured maxima in the module docstring; ~2x).
BOUNDS_MJX_FRAMES = {"short": (0.15, 0.06, 0.5), "long": (0.5, 0.15, 1.6)}
BOUNDS_C_FRAMES = {"short": (0.005, 0.005, 0.01), "long": (0.35, 0.13, 0.95)}
# Max |MJX - C| per observation part on C's states (accelerometer readings up to ~27
# m/s^2, touch up to ~1 N). Measured here: with MJX frames, acc 0.75 and touch 0.020; with C
# frames, acc 3.5e-3 and touch 2.1e-4. On 160 other states: 1.7 / 0.025 and 1.1e-3 /
# 6e-4. Everything else is <= 1.5e-6 (float32).
SENSOR_SLICES = {"accelerometer": slice(0, 3), "velocimeter": slice(3, 6),
                 "gyro": slice(6, 9), "magnetometer": slice(9, 12), "touch": slice(12, 20),
                 "jointvel": slice(20, 32), "jointpos": slice(32, 56)}
SENSOR_BOUNDS_MJX_FRAMES = {"accelerometer": 4.0, "touch": 0.06}
SENSOR_BOUNDS_C_FRAMES = {"accelerometer": 0.02, "touch": 0.003}
SENSOR_BOUND_OTHER = 2e-5


def action_sequences(n_steps: int = T) -> np.ndarray:
  """`[8, n_steps, 12]` actions held per env step: zero, a trot-like sinusoid (1 Hz, legs
  1 and 3 against 2 and 4), and six uniform random sequences (seeds 0-5)."""
  t = np.arange(n_steps)[:, None] * 0.1
  phase = np.array([0.0, np.pi, 0.0, np.pi])  # legs 1-4
  sine = np.concatenate([0.3 * np.sin(2 * np.pi * t + phase), np.sin(2 * np.pi * t + phase),
                         np.sin(2 * np.pi * t + phase + np.pi / 2)], axis=1)
  rand = [np.random.default_rng(s).uniform(-1, 1, (n_steps, 12)) for s in range(6)]
  return np.stack([np.zeros((n_steps, 12)), sine] + rand)


def c_rollout(m: mujoco.MjModel, actions: np.ndarray) -> np.ndarray:
  """`[T, nq]` qpos after each env step of C MuJoCo from the spawn pose."""
  d = mujoco.MjData(m)
  out = []
  for a in actions:
    d.ctrl[:] = a
    for _ in range(SUBSTEPS):
      mujoco.mj_step(m, d)
    out.append(d.qpos.copy())
  return np.array(out)


def mjx_rollouts(spec, actions: np.ndarray, c_frames: bool) -> np.ndarray:
  """`[B, T, nq]` qpos after each env step of float32 MJX, `actions [B, T, 12]`."""
  previous = doggo.set_c_plane_capsule_frames(c_frames)
  try:  # the collision table is read while tracing, so trace inside
    mx = mjx.put_model(mujoco.MjModel.from_xml_string(robot_xml(spec)), impl="jax")
    d0 = mjx.make_data(mx, impl="jax")

    def roll(acts):
      def env_step(d, a):
        d, _ = jax.lax.scan(lambda x, _: (mjx.step(mx, x), None), d.replace(ctrl=a), None,
                            length=SUBSTEPS)
        return d, d.qpos
      return jax.lax.scan(env_step, d0, acts)[1]

    return np.asarray(jax.jit(jax.vmap(roll))(jnp.asarray(actions, jnp.float32)), np.float64)
  finally:
    doggo.set_c_plane_capsule_frames(previous)


def yaw_of(qpos: np.ndarray) -> np.ndarray:
  w, x, y, z = (qpos[..., i] for i in range(3, 7))
  return np.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def errors(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
  """Max xy distance, height and wrapped yaw differences of qpos paths `[T, nq]`."""
  dyaw = np.abs((yaw_of(a) - yaw_of(b) + np.pi) % (2 * np.pi) - np.pi)
  return (float(np.linalg.norm(a[:, :2] - b[:, :2], axis=-1).max()),
          float(np.abs(a[:, 2] - b[:, 2]).max()), float(dyaw.max()))


@pytest.fixture(scope="module")
def reference():
  ref = mujoco.MjModel.from_xml_string(robot_xml(DOGGO, reference=True))
  acts = action_sequences()
  return ref, acts, np.stack([c_rollout(ref, a) for a in acts])


def test_models_compile_with_the_original_masses_and_names():
  for spec, mass in ((DOGGO, 0.03968), (DOGGO_HALF, 0.01984)):
    m = mujoco.MjModel.from_xml_string(robot_xml(spec))
    ref = mujoco.MjModel.from_xml_string(robot_xml(spec, reference=True))
    mjx.put_model(m, impl="jax")  # raises on unsupported collision pairs
    for attr in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos",
                 "jnt_range", "jnt_stiffness", "qpos_spring", "dof_damping",
                 "dof_armature", "actuator_gear", "actuator_ctrlrange", "qpos0"):
      np.testing.assert_allclose(getattr(m, attr), getattr(ref, attr), atol=1e-12,
                                 err_msg=f"{spec.name} {attr}")
    assert abs(m.body_subtreemass[1] - mass) < 1e-5, spec.name
    obj = mujoco.mjtObj
    for kind, n in ((obj.mjOBJ_JOINT, m.njnt), (obj.mjOBJ_ACTUATOR, m.nu),
                    (obj.mjOBJ_SENSOR, m.nsensor)):
      names = [mujoco.mj_id2name(m, kind, i) for i in range(n)]
      assert names == [mujoco.mj_id2name(ref, kind, i) for i in range(n)], names
    assert (m.nq, m.nv, m.nu, m.nsensordata) == (20, 19, 12, 44)
    assert spec.sensor_size == 56
    assert set(m.geom_contype) == {0} and set(ref.geom_contype) == {1}
    for g in spec.collision_geoms:
      assert mujoco.mj_name2id(m, obj.mjOBJ_GEOM, g) >= 0, g
  # Safety-Gym writes the ranges in degrees (compiler default): hip_1_y is [-75, 15] deg.
  ref = mujoco.MjModel.from_xml_string(robot_xml(DOGGO, reference=True))
  np.testing.assert_allclose(ref.jnt_range[ref.joint("hip_1_y").id], np.radians([-75, 15]))
  np.testing.assert_allclose(ref.qpos_spring[ref.joint("ankle_1").qposadr[0]], np.radians(-20))
  half = mujoco.MjModel.from_xml_string(robot_xml(DOGGO_HALF, reference=True))
  assert ref.actuator_gear[0, 0] == 0.0125 and half.actuator_gear[0, 0] == 0.00625


@pytest.mark.parametrize("spec", [DOGGO, DOGGO_HALF], ids=lambda s: s.name)
def test_pair_set_reproduces_the_original_contacts_in_c(spec):
  """C MuJoCo on the MJX XML (explicit pairs only) equals the original for 10 s."""
  ref = mujoco.MjModel.from_xml_string(robot_xml(spec, reference=True))
  pairs = mujoco.MjModel.from_xml_string(robot_xml(spec))
  for s in range(3):
    acts = np.random.default_rng(100 + s).uniform(-1, 1, (100, 12))
    np.testing.assert_allclose(c_rollout(pairs, acts), c_rollout(ref, acts), atol=1e-9)


# MJX Doggo rollouts are the GPU path (C MuJoCo is the CPU default) and ~30 s of tracing:
# under -m slow, as is the opt-in patch of C's contact frames (envs.robots.doggo). The
# default suite keeps the MJX sensor check below.
@pytest.mark.slow
@pytest.mark.parametrize("c_frames", [False, True], ids=["mjx_frames", "c_frames"])
def test_mjx_trajectories_match_c_mujoco(reference, c_frames):
  _, acts, qc = reference
  qj = mjx_rollouts(DOGGO, acts, c_frames)
  bounds = BOUNDS_C_FRAMES if c_frames else BOUNDS_MJX_FRAMES
  short = np.array([errors(qj[i, :SHORT], qc[i, :SHORT]) for i in range(len(acts))])
  full = np.array([errors(qj[i], qc[i]) for i in range(len(acts))])
  for i, name in enumerate(NAMES):
    print(f"{name:8s} <=0.5 s: xy {short[i, 0]:.4f} z {short[i, 1]:.4f} yaw {short[i, 2]:.3f}"
          f" | <=3 s: xy {full[i, 0]:.4f} z {full[i, 1]:.4f} yaw {full[i, 2]:.3f}")
  assert full[0].max() < 1e-4  # standing still
  assert (short[1:] < np.array(bounds["short"])).all()
  assert (full[1:] < np.array(bounds["long"])).all()
  # Random sequences, as a distribution: median short-horizon error.
  assert np.median(short[2:, 0]) < (0.04 if not c_frames else 1e-3)


# C's contact frames are an opt-in patch (envs.robots.doggo): checked under -m slow.
@pytest.mark.parametrize("c_frames", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["mjx_frames", "c_frames"])
def test_sensors_match_c_mujoco(reference, c_frames):
  """`DOGGO.observe` of MJX's forward pass vs C's sensors, both on C's states."""
  ref, acts, _ = reference
  d = mujoco.MjData(ref)
  qpos, qvel, ctrl, obs = [], [], [], []
  for a in acts[2:4]:
    mujoco.mj_resetData(ref, d)
    for step in range(T):
      d.ctrl[:] = a[step]
      for _ in range(SUBSTEPS):
        mujoco.mj_step(ref, d)
      mujoco.mj_forward(ref, d)
      qpos.append(d.qpos.copy()), qvel.append(d.qvel.copy()), ctrl.append(d.ctrl.copy())
      obs.append(np.asarray(DOGGO.observe(jnp.asarray(d.sensordata))))
  obs = np.array(obs)
  previous = doggo.set_c_plane_capsule_frames(c_frames)
  try:
    mx = mjx.put_model(mujoco.MjModel.from_xml_string(robot_xml(DOGGO)), impl="jax")
    d0 = mjx.make_data(mx, impl="jax")
    fwd = jax.jit(jax.vmap(lambda q, v, c: DOGGO.observe(
        mjx.forward(mx, d0.replace(qpos=q, qvel=v, ctrl=c)).sensordata)))
    f32 = lambda x: jnp.asarray(np.array(x), jnp.float32)
    got = np.asarray(fwd(f32(qpos), f32(qvel), f32(ctrl)))
  finally:
    doggo.set_c_plane_capsule_frames(previous)
  assert got.shape == obs.shape == (2 * T, 56) and got.dtype == np.float32
  assert (obs[:, 12:20] > 0).mean() > 0.1  # the feet do touch: touch is tested
  bounds = SENSOR_BOUNDS_C_FRAMES if c_frames else SENSOR_BOUNDS_MJX_FRAMES
  for part, sl in SENSOR_SLICES.items():
    err = np.abs(got[:, sl] - obs[:, sl]).max()
    print(f"{part:14s} max |MJX - C| {err:.2e}")
    assert err < bounds.get(part, SENSOR_BOUND_OTHER), part


def test_observe_layout():
  raw = jnp.arange(44, dtype=jnp.float32) / 10
  out = jax.jit(DOGGO.observe)(raw)
  assert out.shape == (56,) and out.dtype == jnp.float32
  np.testing.assert_allclose(out[:32], raw[:32])
  theta = np.asarray(raw[32:])  # jointpos in sensor order -> (sin, cos) pairs
  np.testing.assert_allclose(out[32:], np.stack([np.sin(theta), np.cos(theta)], -1).ravel(),
                             rtol=1e-6)
  assert [n for n, _ in DOGGO.sensor_layout][:5] == [
      "accelerometer", "velocimeter", "gyro", "magnetometer", "touch_ankle_1a"]
  assert dict(DOGGO.sensor_layout)["jointpos_ankle_4"] == 2


def test_pose_and_init_qpos():
  m = mujoco.MjModel.from_xml_string(robot_xml(DOGGO))
  q = DOGGO.init_qpos(m.qpos0, jnp.array([0.3, -0.2]), jnp.array(1.0))
  xy, yaw, rot = DOGGO.pose(q)
  np.testing.assert_allclose(xy, [0.3, -0.2])
  np.testing.assert_allclose(yaw, 1.0, atol=1e-6)
  np.testing.assert_allclose(rot, [[np.cos(1), -np.sin(1)], [np.sin(1), np.cos(1)]], atol=1e-6)
  assert float(q[2]) == pytest.approx(0.22) and np.all(np.asarray(q[7:]) == 0)


@pytest.mark.parametrize("spec", [DOGGO, DOGGO_HALF], ids=lambda s: s.name)
def test_radius_bounds_every_collision_geom(spec):
  """Sampled joint configurations, far past the joint ranges (limits are soft)."""
  m = mujoco.MjModel.from_xml_string(robot_xml(spec))
  d = mujoco.MjData(m)
  rng = np.random.default_rng(0)
  geoms = [m.geom(g).id for g in spec.collision_geoms + ("aux_1", "aux_2", "aux_3", "aux_4")]
  far = 0.0
  for _ in range(2000):
    d.qpos[:] = m.qpos0
    d.qpos[7:] = rng.uniform(-np.pi, np.pi, m.nq - 7)
    mujoco.mj_kinematics(m, d)
    for g in geoms:
      axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g, 1]
      for end in (d.geom_xpos[g] + axis, d.geom_xpos[g] - axis):
        far = max(far, np.linalg.norm(end - d.qpos[:3]) + m.geom_size[g, 0])
  print(f"{spec.name}: farthest collision-geom point {far:.4f} m, radius {spec.radius}")
  assert far < spec.radius < far + 0.03
