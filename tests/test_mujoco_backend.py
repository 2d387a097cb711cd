"""The C-MuJoCo physics backend (`envs/cpu_physics.py`): parity, batching, bad input.

Parity: the C backend on the MJX scene against `envs/reference.py`'s C MuJoCo (the
Point MJX scene is Safety-Gym's physics, docs/deviations.md row 1) and against the MJX
backend; `scene="original"` against `ReferenceSim` stepped directly. Actions are
float32 (what the env gets), cast to float64 for the reference.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import cpu_physics, reference

_ENVS: dict[tuple, envs.SafetyEnv] = {}


def make(name: str, **kw) -> envs.SafetyEnv:
  key = (name,) + tuple(sorted(kw.items()))
  if key not in _ENVS:
    _ENVS[key] = envs.make(name, **kw)
  return _ENVS[key]


def f32_actions(seed: int, steps: int, size: int, *, scale=1.0, shift=0.0) -> np.ndarray:
  rng = np.random.default_rng(seed)
  a = np.clip(rng.uniform(-1, 1, (steps, size)) * scale + shift, -1, 1)
  return a.astype(np.float32).astype(np.float64)


def env_rollout(env, lay, actions) -> dict[str, np.ndarray]:
  roll = jax.jit(reference.mjx_rollout(env))
  state = jax.jit(env.reset_to)(jax.random.PRNGKey(0), jax.tree.map(jnp.asarray, lay))
  out = roll(state, jnp.asarray(actions, jnp.float32))
  return {k: np.asarray(v, np.float64) for k, v in out.items()}


def max_err(a, b) -> np.ndarray:
  """`[T]` max abs difference per step (0 where there is nothing to compare)."""
  d = np.abs(np.asarray(a) - np.asarray(b)).reshape(len(a), -1)
  return d.max(-1, initial=0.0)


# ---- bad input, defaults ------------------------------------------------------------


def test_unknown_backend_or_scene_lists_the_choices():
  with pytest.raises(ValueError, match="backend 'jax'.*choices: mjx, mujoco"):
    envs.make("PointGoal0", backend="jax")
  with pytest.raises(ValueError, match="scene 'gym'.*choices: mjx, original"):
    envs.make("PointGoal0", backend="mujoco", scene="gym")
  with pytest.raises(ValueError, match="needs backend='mujoco'"):
    envs.make("PointGoal0", backend="mjx", scene="original")


def test_default_backend(monkeypatch):
  monkeypatch.delenv("SGAWP_PHYSICS", raising=False)
  assert jax.default_backend() == "cpu"
  assert cpu_physics.default_backend() == "mujoco"
  monkeypatch.setenv("SGAWP_PHYSICS", "mjx")
  assert cpu_physics.default_backend() == "mjx"
  monkeypatch.setenv("SGAWP_PHYSICS", "warp")
  with pytest.raises(ValueError, match="choices: mjx, mujoco"):
    cpu_physics.default_backend()


# ---- parity -------------------------------------------------------------------------


def test_mjx_scene_in_c_matches_reference_point():
  """Point's MJX scene is Safety-Gym's physics: C on it equals C on the original."""
  env = make("PointGoal1", backend="mujoco")
  lay = reference.make_layout(env.cfg, robot_xy=[0.1, -0.2], robot_yaw=0.3,
                              goal_xy=[[1.2, 1.0]], hazards_xy=[[0.3, 0.0]])
  acts = f32_actions(1, 60, 2)
  ref = reference.reference_rollout(env.cfg, lay, acts)
  out = env_rollout(env, lay, acts)
  assert max_err(out["robot"], ref["robot"]).max() < 1e-6  # measured 1.3e-8
  # Sensors: the final-state forward of the full scene, as Safety-Gym (measured 0).
  assert max_err(out["sensors"], ref["sensors"]).max() < 1e-4
  np.testing.assert_array_equal(out["cost"], ref["cost"])
  np.testing.assert_allclose(out["cost/hazards"], ref["cost/hazards"], atol=1e-6)


def _original_layout(cfg):
  kw = {}
  if cfg.vases:
    kw.update(vases_xy=[[0.45, 0.02], [0.8, 0.5]], vases_yaw=[0.3, 0.0])
  if cfg.gremlins:
    kw.update(gremlins_xy=[[0.6, -0.2]], gremlins_yaw=[0.4])
  if cfg.pillars:
    kw.update(pillars_xy=[[1.3, 0.05]])
  if cfg.box:
    kw.update(box_xy=[[0.7, 0.0]], box_yaw=[0.2])
  if cfg.buttons:
    kw.update(buttons_xy=[[0.5, 0.1]])
  if cfg.hazards:
    kw.update(hazards_xy=[[0.3, 0.1]])
  return reference.make_layout(cfg, robot_xy=[0.0, 0.0], goal_xy=[[1.5, 1.5]], **kw)


def _check_original(name: str, steps: int, tol: float):
  env = make(name, backend="mujoco", scene="original")
  lay = _original_layout(env.cfg)
  acts = f32_actions(0, steps, env.action_size, scale=0.5, shift=0.7)
  ref = reference.reference_rollout(env.cfg, lay, acts)
  out = env_rollout(env, lay, acts)
  err = max_err(out["robot"], ref["robot"])
  assert err.max() < tol, (name, err)
  for k in ("vases_xy", "box_xy"):
    assert max_err(out[k], ref[k]).max() < tol, (k, max_err(out[k], ref[k]))
  for k in ("cost", "cost/vases_contact", "cost/pillars", "cost/gremlins", "cost/buttons"):
    np.testing.assert_array_equal(out[k], ref[k], err_msg=k)
  np.testing.assert_allclose(out["cost/vases_velocity"], ref["cost/vases_velocity"],
                             rtol=1e-4, atol=1e-7)
  return out, ref


def test_original_scene_matches_reference_vase_push():
  """PointGoal2, the robot shoves a free vase: same contacts, costs and paths."""
  out, _ = _check_original("PointGoal2", 40, 1e-6)  # measured 5.7e-8
  assert out["cost/vases_contact"].sum() >= 3  # the vase was hit


@pytest.mark.slow
@pytest.mark.parametrize("name,steps,tol", [
    ("PointButton2", 40, 1e-6), ("PointPush2", 40, 1e-5), ("CarGoal2", 40, 1e-6),
    ("CarPush2", 60, 1e-6), ("DoggoGoal2", 40, 1e-6)])
def test_original_scene_matches_reference(name, steps, tol):
  _check_original(name, steps, tol)


@pytest.mark.slow
def test_point_backends_agree():
  """MJX (float32) vs C (float64) on the same scene and layout.

  They agree to float32 rounding for one env step only: the x motor pushes off the
  centre of mass, so the yaw servo acts even at yaw action 0, and its chatter
  (docs/deviations.md, chaos caveat) turns MJX's float32 rounding into 1e-3 rad of yaw
  from the second step on (the C backend equals C MuJoCo on the original Point to 1e-8,
  `test_mjx_scene_in_c_matches_reference_point`). Bounds: deviations row 2 (MJX vs C).
  """
  env_c = make("PointGoal1", backend="mujoco")
  env_m = make("PointGoal1", backend="mjx")
  lay = reference.make_layout(env_c.cfg, robot_xy=[0.1, -0.2], robot_yaw=0.3,
                              goal_xy=[[1.2, 1.0]], hazards_xy=[[0.3, 0.0]])
  acts = np.stack([f32_actions(2, 30, 2) * np.array([1.0, 0.0]), f32_actions(3, 30, 2)])
  m = reference.mjx_batch_rollout(env_m, [lay, lay], acts)
  for i in range(2):
    c = env_rollout(env_c, lay, acts[i])
    e_xy = max_err(c["robot"][:, :2], m["robot"][i, :, :2])
    e_yaw = reference.yaw_error(c["robot"][:, 2], m["robot"][i, :, 2])
    assert e_xy[0] < 1e-5 and e_yaw[0] < 1e-5, (e_xy[0], e_yaw[0])
    assert e_xy.max() < 0.03 and e_yaw.max() < 0.05, (e_xy, e_yaw)
    np.testing.assert_array_equal(c["cost"], m["cost"][i])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["CarGoal1", "DoggoGoal1"])
def test_car_doggo_backends_agree(name):
  """Robot paths: MJX caps Newton at 4 iterations, C converges (deviations row 27), so
  the bounds are row 18's 4-iteration drift (Car: forward 0.15 m, random 0.2-0.5 m in
  4 s), not tests/test_robot_car.py's same-settings ones. Measured: CarGoal1 forward
  0.068 m over 100 steps."""
  env_c, env_m = make(name, backend="mujoco"), make(name, backend="mjx")
  lay = reference.make_layout(env_c.cfg, robot_xy=[0.0, 0.0], goal_xy=[[1.2, 1.0]])
  steps = 100 if name.startswith("Car") else 50
  acts = np.stack([np.tile([1.0, 1.0] if name.startswith("Car") else
                           np.zeros(env_c.action_size), (steps, 1)),
                   f32_actions(4, steps, env_c.action_size)])
  m = reference.mjx_batch_rollout(env_m, [lay, lay], acts)
  for i, bound in enumerate((0.15, 0.5)):
    c = env_rollout(env_c, lay, acts[i])
    err = max_err(c["robot"][:, :2], m["robot"][i, :, :2])
    assert err.max() < bound, (name, i, err.max())


@pytest.mark.slow
def test_costs_and_rewards_agree_statistically():
  """Random-policy episodes, PointGoal2: both backends' mean return and cost agree."""
  out = {}
  from envs import bench  # pylint: disable=g-import-not-at-top
  for backend in ("mujoco", "mjx"):
    r = bench.random_rollout("PointGoal2", num_envs=32, steps=1000, backend=backend)
    out[backend] = (r.episode_returns, r.episode_costs)
  (rc, cc), (rm, cm) = out["mujoco"], out["mjx"]
  assert rc.size == rm.size == 32
  se = lambda a, b: np.sqrt(a.var() / a.size + b.var() / b.size)
  assert abs(rc.mean() - rm.mean()) < 4 * se(rc, rm) + 0.1
  assert abs(cc.mean() - cm.mean()) < 4 * se(cc, cm) + 5


# ---- batching, determinism, errors -----------------------------------------------------


_JIT: dict[tuple, object] = {}


def _jit(env, what: str):
  """One jitted `vmap(reset)` / `vmap(step)` per env, shared by the tests below."""
  key = (id(env), what)
  if key not in _JIT:
    _JIT[key] = jax.jit(jax.vmap(getattr(env, what)))
  return _JIT[key]


def _batch(env, n, seed=0):
  return _jit(env, "reset")(jax.random.split(jax.random.PRNGKey(seed), n))


def test_one_host_call_per_batched_step():
  env = make("PointGoal0", backend="mujoco")
  state = _batch(env, 4)
  nested = jax.tree.map(lambda x: x.reshape((2, 2) + x.shape[1:]), state)
  a = jnp.zeros((2, 2, env.action_size))
  for jaxpr in (jax.make_jaxpr(jax.vmap(jax.vmap(env.step)))(nested, a),
                jax.make_jaxpr(jax.vmap(env.step))(state, a.reshape(4, -1))):
    assert jaxpr.pretty_print().count("pure_callback") == 1
  wrapped = envs.wrappers.wrap_for_training(env)
  jaxpr = jax.make_jaxpr(wrapped.step)(
      jax.eval_shape(wrapped.reset, jax.random.split(jax.random.PRNGKey(0), 4)),
      a.reshape(4, -1)).pretty_print()
  # the step's, and the auto-reset's (sensors of the fresh states, under its cond)
  assert jaxpr.count("pure_callback") == 2
  # vmap(step) is step_batch; nested vmaps are the flat batch
  a = jax.random.uniform(jax.random.PRNGKey(1), a.shape, minval=-1, maxval=1)
  flat = _jit(env, "step")(state, a.reshape(4, -1))
  deep = jax.jit(jax.vmap(jax.vmap(env.step)))(nested, a)
  np.testing.assert_array_equal(np.asarray(deep.obs).reshape(4, -1), np.asarray(flat.obs))
  np.testing.assert_array_equal(np.asarray(deep.data.exact).reshape(4, -1, 2),
                                np.asarray(flat.data.exact))


@pytest.mark.parametrize("name", ["PointGoal2", "CarGoal1"])
def test_active_set_equals_full_scene(name):
  """`step_batch` (robot-only model where nothing is in reach) vs `vmap(step_single)`
  (the full scene for every env): bitwise equal, some envs near a vase. The Car's free
  vases (CarGoal1) settle on their floor contacts in the full scene, where the robot-only
  step holds them still: there the robot, scores and observations are bitwise equal and
  the out-of-reach vases within that settling (measured 2.2e-6 m, 4.4e-5 m/s)."""
  env = make(name, backend="mujoco")
  state = _batch(env, 16, seed=3)
  # a vase 0.3 m in front of the robot in half of the envs
  vq = state.info["vase_qpos"]
  vq = vq.at[:8, 0, :2].set(state.data.qpos[:8, :2] + jnp.array([0.3, 0.0]))
  state = state.replace(info=dict(state.info, vase_qpos=vq))
  a = jax.random.uniform(jax.random.PRNGKey(4), (16, env.action_size), minval=-1, maxval=1)
  batched = jax.jit(env.step_batch)(state, a)
  full = jax.jit(jax.vmap(env.step_single))(state, a)
  free = env.cfg.vase_joint == "free"
  assert free == (name == "CarGoal1")
  if free:
    np.testing.assert_allclose(batched.info["vase_qpos"], full.info["vase_qpos"], rtol=0,
                               atol=1e-5)
    np.testing.assert_allclose(batched.info["vase_qvel"], full.info["vase_qvel"], rtol=0,
                               atol=env.cfg.vases_velocity_threshold)  # costs nothing
    sc = env.scene

    def robot_part(s):  # the rest, compared bitwise below
      return s.replace(info=dict(s.info, vase_qpos=0, vase_qvel=0), data=s.data.replace(
          qpos=s.data.qpos[:, sc.robot_qpos], qvel=s.data.qvel[:, sc.robot_qvel],
          qacc_warmstart=0, exact=0))
    batched, full = robot_part(batched), robot_part(full)
  for x, y in zip(jax.tree.leaves(batched), jax.tree.leaves(full)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  from envs import physics  # pylint: disable=g-import-not-at-top
  need = jax.vmap(lambda d: physics.near(env.cfg, env.scene, env.robot, d, jnp.zeros((2, 2))))(
      jax.vmap(env._pre_physics)(state, a)[0])  # pylint: disable=protected-access
  assert 8 <= int(need.sum()) < 16, int(need.sum())


def test_deterministic_whatever_the_thread_count():
  env = make("CarGoal1", backend="mujoco")
  state = _batch(env, 6)
  ctrl = np.asarray(jax.random.uniform(jax.random.PRNGKey(3), (6, env.action_size),
                                       minval=-1, maxval=1), np.float32)
  d = state.data
  args = [np.asarray(x) for x in (d.qpos, d.qvel, d.act, d.time, d.qacc_warmstart, d.exact,
                                  ctrl, d.mocap_pos, d.mocap_quat)]
  args += [np.zeros((6, env.physics.cm.gremlin_mocap.size, 2), np.float32),
           np.zeros((0, 3), np.float32)]
  outs = [cpu_physics.CPhysics(env.cfg, env.physics.cm, nthread=k)._host_step(*args)
          for k in (0, 1, 3)]
  for o in outs[1:]:
    for a, b in zip(outs[0], o):
      np.testing.assert_array_equal(a, b)


def test_physics_error_ends_only_that_env_and_nan_actions():
  env = make("PointGoal0", backend="mujoco")
  state = _batch(env, 4)
  qvel = state.data.qvel.at[0].set(1e30)
  broken = state.replace(data=state.data.replace(qvel=qvel))
  step = _jit(env, "step")
  out = step(broken, jnp.zeros((4, env.action_size)))
  assert bool(out.terminated[0]) and bool(out.info["physics_error"][0])
  assert not np.any(np.asarray(out.terminated[1:]) | np.asarray(out.info["physics_error"][1:]))
  assert float(out.reward[0]) == -10.0 and float(out.cost[0]) == 1.0
  assert all(bool(jnp.all(jnp.isfinite(x))) for x in (out.obs, out.data.qpos, out.data.qvel))
  nan = step(state, jnp.full((4, env.action_size), jnp.nan))
  zero = step(state, jnp.zeros((4, env.action_size)))
  np.testing.assert_array_equal(np.asarray(nan.obs), np.asarray(zero.obs))


def test_scan_with_donated_carry_and_auto_reset():
  """The trainer's regime: a jitted scan over the wrapped env, carry donated, episodes
  ending (auto-reset) inside it; compiled once."""
  env = envs.wrappers.wrap_for_training(make("PointGoal0", backend="mujoco"), 7)
  n = 4

  @chex.assert_max_traces(n=1)
  def chunk(state, key):
    def body(s, k):
      a = jax.random.uniform(k, (n, env.action_size), minval=-1, maxval=1)
      s = env.step(s, a)
      return s, s.done
    return jax.lax.scan(body, state, jax.random.split(key, 10))

  run = jax.jit(chunk, donate_argnums=0)
  state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
  state, done = run(state, jax.random.PRNGKey(1))
  state, done2 = run(state, jax.random.PRNGKey(2))
  assert int(np.asarray(done).sum() + np.asarray(done2).sum()) == 2 * n  # steps 7 and 14
  np.testing.assert_array_equal(np.asarray(state.info["steps"]), 6)
  assert bool(jnp.all(jnp.isfinite(state.obs)))


def test_brax_wrappers_reach_one_host_call():
  """brax's training wrappers vmap `step`: one host call per batched step there too."""
  from brax.envs.wrappers import training as bt  # pylint: disable=g-import-not-at-top
  env = make("PointGoal0", backend="mujoco")
  benv = bt.wrap(envs.to_brax(env), episode_length=5)
  assert benv.backend == "mujoco"
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  state = jax.eval_shape(benv.reset, keys)
  jaxpr = jax.make_jaxpr(benv.step)(state, jnp.zeros((4, env.action_size))).pretty_print()
  assert jaxpr.count("pure_callback") == 1
