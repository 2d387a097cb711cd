"""The env contract: registry, observation sizes, tracing, finiteness, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from conftest import NUM_ENVS, SHORT_EPISODE, _traced_once, float_leaves_finite
from envs import base as envs_base, registry

POINT = ["PointGoal0", "PointGoal1", "PointGoal2", "PointButton0", "PointButton1",
         "PointButton2", "PointPush0", "PointPush1", "PointPush2"]
ALL = POINT + [n.replace("Point", r) for r in ("Car", "Doggo") for n in POINT]
# Spec §7: Point sensors 12, Car 24, Doggo 56; then 16 per lidar.
SENSORS = {"Point": 12, "Car": 24, "Doggo": 56, "DoggoHalf": 56}
LIDAR_COUNT = {"Goal0": 1, "Goal1": 3, "Goal2": 3, "Button0": 2, "Button1": 4,
               "Button2": 4, "Push0": 2, "Push1": 4, "Push2": 4}


def _split(name: str) -> tuple[str, str]:
  robot = next(r for r in ("Point", "Car", "DoggoHalf", "Doggo") if name.startswith(r))
  return robot, name[len(robot):]


def _default_backend(name: str) -> str:
  """The backend an env family runs on in the default suite.

  Point runs on MJX (the backend these tests pin). The Car and Doggo run on C MuJoCo,
  their default on a CPU: their MJX programs take 1-2 min each to compile here, so the
  MJX Car and Doggo variants of these checks run under `-m slow` (the long rollouts
  and `test_mjx_car_doggo_shapes_and_traces`).
  """
  return "mjx" if _split(name)[0] == "Point" else "mujoco"


OBS_SIZE = {n: SENSORS[_split(n)[0]] + 16 * LIDAR_COUNT[_split(n)[1]] for n in ALL}
# Safety-Gymnasium's order after the 12 sensor dims (spec §7).
LIDARS = {"Goal0": ["goal"], "Goal1": ["goal", "hazards", "vases"],
          "Button0": ["buttons", "goal"],
          "Button1": ["buttons", "goal", "hazards", "gremlins"],
          "Push0": ["goal", "box"], "Push1": ["goal", "hazards", "pillars", "box"]}
KEY = jax.random.PRNGKey(0)


# ---- registry -------------------------------------------------------------------------


def test_names_and_aliases():
  assert envs.names() == ALL
  for name in ALL:
    assert registry.resolve(f"Safety{name}-v0") == registry.resolve(name)
    assert registry.resolve(name).name == name
  assert envs.make("SafetyPointGoal0-v0").cfg == envs.make("PointGoal0").cfg
  # Spec §7 sizes, read off built env objects (the table OBS_SIZE is checked per env below).
  sizes = {n: envs.make(n, backend="mjx").observation_size
           for n in ("CarGoal1", "DoggoGoal1", "CarPush2", "DoggoButton0")}
  assert sizes == {"CarGoal1": 72, "DoggoGoal1": 104, "CarPush2": 88, "DoggoButton0": 88}


def test_robot_overrides_and_variant():
  car, point = registry.resolve("CarPush1"), registry.resolve("PointPush1")
  assert (car.box_size, car.box_keepout, car.box_density) == (0.125, 0.125, 0.0005)
  assert (point.box_size, point.box_keepout, point.box_density) == (0.2, 0.2, 0.001)
  half = registry.resolve("DoggoHalfGoal2")
  assert half.robot == "DoggoHalf" and half.name == "DoggoHalfGoal2"
  assert "DoggoHalfGoal2" not in envs.names()


@pytest.mark.parametrize("bad", ["PointGoal3", "CarGoal", "TruckGoal1", "pointgoal1", "PointGoal1-v1",
                                 "SafetyPointGoal1-v1", "", 7])
def test_unknown_name_lists_the_valid_ones(bad):
  with pytest.raises(ValueError) as err:
    envs.make(bad)
  msg = str(err.value)
  assert repr(bad) in msg
  assert all(name in msg for name in ALL)


def test_overrides():
  env = envs.make("PointGoal1", episode_length=7, hazards=3)
  assert env.cfg.episode_length == 7 and env.episode_length == 7 and env.cfg.hazards == 3
  assert envs.wrappers.wrap_for_training(env).episode_length == 7
  with pytest.raises(ValueError, match="hazzards") as err:
    envs.make("PointGoal1", hazzards=3)
  assert "hazards" in str(err.value) and "episode_length" in str(err.value)
  with pytest.raises(ValueError, match="Newton"):
    envs.make("CarGoal1", solver="newton")
  cg = envs.registry.with_overrides(envs.resolve("CarGoal1"), solver="CG")
  assert 'solver="CG"' in envs.scene.build_xml(cg)


# ---- observation ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ALL)
def test_observation_size_and_layout(name, envcache):
  env = envcache.env(name)
  assert env.observation_size == OBS_SIZE[name]
  state = jax.eval_shape(env.reset, KEY)
  assert state.obs.shape == (env.observation_size,) and state.obs.dtype == jnp.float32
  assert state.reward.shape == state.cost.shape == state.terminated.shape == ()
  lay = env.observation_layout()
  sensors = ["accelerometer", "velocimeter", "gyro", "magnetometer"]
  robot, task = _split(name)
  level = task.replace("2", "1")
  parts = list(lay)
  assert parts[:4] == sensors
  assert parts[-LIDAR_COUNT[task]:] == [f"{g}_lidar" for g in LIDARS[level]]
  spans = list(lay.values())
  assert spans[0][0] == 0 and spans[-1][1] == env.observation_size
  assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
  assert sum(hi - lo for lo, hi in spans[:-LIDAR_COUNT[task]]) == SENSORS[robot]
  assert all(hi - lo == 16 for lo, hi in spans[-LIDAR_COUNT[task]:])
  assert all(hi - lo == 3 for lo, hi in spans[:4])
  if robot == "Car":
    assert parts[4:6] == ["ballangvel_rear", "ballquat_rear"]
  if robot.startswith("Doggo"):  # touch 1a..4a, 1b..4b, then joint velocities, angles
    assert parts[4:12] == [f"touch_ankle_{i}{s}" for s in "ab" for i in range(1, 5)]


@pytest.mark.envs("PointGoal0", "PointGoal1", "PointButton1", "PointPush1", "PointGoal2",
                  "PointButton0", "PointButton2", "PointPush0", "PointPush2", *ALL[9:])
def test_step_keeps_shapes_and_dtypes(env_name, envcache):
  _check_step_shapes(envcache.get(env_name, backend=_default_backend(env_name)))


def _check_step_shapes(c):
  s0 = c.reset(KEY)
  s1 = c.step(s0, jnp.linspace(0.3, -0.2, c.env.action_size))
  assert jax.tree.structure(s0) == jax.tree.structure(s1)
  for a, b in zip(jax.tree.leaves(s0), jax.tree.leaves(s1)):
    assert a.shape == b.shape and a.dtype == b.dtype
  assert s1.obs.shape == (c.env.observation_size,)
  assert s1.cost.dtype == jnp.float32 and s1.terminated.dtype == jnp.bool_
  # The sensors read gravity and the magnetic field at reset (spec §1). Car and Doggo
  # spawn touching (in float32 a hair above) or above the floor, so their first reading
  # is free fall (docs/deviations.md).
  if c.env.cfg.robot == "Point":
    np.testing.assert_allclose(np.asarray(s0.obs[2]), 9.81, atol=1e-3)
  np.testing.assert_allclose(np.linalg.norm(np.asarray(s0.obs[9:12])), 0.5, atol=1e-5)


# ---- tracing ----------------------------------------------------------------------------


def test_trace_check_has_teeth():
  f = jax.jit(_traced_once(lambda x: x + 1, "probe_trace_check"))
  f(jnp.zeros(2))
  f(jnp.ones(2))  # same shapes: no retrace
  with pytest.raises(AssertionError, match="traced > 1"):
    f(jnp.zeros(3))


@pytest.mark.envs("PointGoal0", "PointGoal1", "PointButton1", "PointPush1", "CarGoal0",
                  "DoggoGoal0")
def test_reset_and_step_trace_once(env_name, envcache):
  """Every output state feeds back into the same compiled step (no retrace)."""
  _check_trace_once(envcache.get(env_name, backend=_default_backend(env_name)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["CarGoal0", "DoggoGoal0"])
def test_mjx_car_doggo_shapes_and_traces(name, envcache):
  """The two checks above on the MJX backend for the Car and Doggo (the GPU path)."""
  c = envcache.get(name)
  _check_step_shapes(c)
  _check_trace_once(c)


def _check_trace_once(c):
  from conftest import make_layout  # pylint: disable=g-import-not-at-top
  # `c`'s jitted functions fail on a second trace.
  a = c.reset(KEY)
  b = c.reset(jax.random.PRNGKey(1))
  r = c.reset_to(KEY, make_layout(c.env))
  for s in (a, b, r):
    s = c.step(s, jnp.linspace(1.0, 0.5, c.env.action_size))
    s = c.step(s, jnp.linspace(-1.0, 0.1, c.env.action_size))
    assert bool(jnp.all(jnp.isfinite(s.obs)))
  assert not bool(jnp.all(a.obs == b.obs))


# ---- long rollouts ----------------------------------------------------------------------


def _rollout(c, num_envs: int, steps: int, seed: int = 0):
  keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
  state = c.reset(keys)
  akey = jax.random.PRNGKey(seed + 1)
  size = c.env.action_size
  episodes = 0
  for t in range(steps):
    akey, k = jax.random.split(akey)
    # Random actions, partly out of range (clipped by the env).
    state = c.step(state, jax.random.uniform(k, (num_envs, size), minval=-1.5, maxval=1.5))
    assert bool(jnp.all(jnp.isfinite(state.obs))) and bool(jnp.all(jnp.isfinite(state.reward)))
    assert not bool(jnp.any(state.terminated)), f"terminated at step {t}"
    assert bool(jnp.all((state.cost == 0) | (state.cost == 1)))
    assert bool(jnp.all(jnp.abs(state.reward) <= c.env.cfg.reward_clip))
    episodes += int(jnp.sum(state.truncated))
    if t % 50 == 49:
      assert float_leaves_finite(state)
  lo = c.env.robot.sensor_size  # the lidar part of the observation lies in [0, 1]
  assert bool(jnp.all((state.obs[:, lo:] >= 0) & (state.obs[:, lo:] <= 1)))
  return state, episodes


@pytest.mark.envs("PointGoal0", "PointGoal1", "PointButton1", "PointPush1", "PointGoal2",
                  "PointButton0", "PointButton2", "PointPush0", "PointPush2",
                  "CarPush1", *[n for n in ALL[9:] if n != "CarPush1"])
def test_no_nan_over_random_rollouts(env_name, envcache):
  c = envcache.wrapped(env_name, SHORT_EPISODE, backend=_default_backend(env_name))
  # Two auto-resets for the slow robots (their long rollouts run under -m slow).
  n = 3 if c.env.cfg.robot == "Point" else 2
  steps = n * SHORT_EPISODE + 20  # ends mid-episode, so the robots are moving
  state, episodes = _rollout(c, num_envs=NUM_ENVS, steps=steps)
  assert episodes == NUM_ENVS * n  # auto-reset ran: fresh episodes too
  # The robots moved (random actions are not a no-op).
  assert float(jnp.std(state.obs[:, 3:5])) > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_no_nan_over_long_random_rollouts(name, envcache):
  c = envcache.wrapped(name, 1000)
  _, episodes = _rollout(c, num_envs=NUM_ENVS, steps=2500, seed=5)
  assert episodes == NUM_ENVS * 2


# ---- bad input --------------------------------------------------------------------------


def test_wrong_action_shape_is_a_trace_time_error(envcache):
  c = envcache.get("PointGoal0")
  state = c.reset(KEY)
  step = jax.jit(c.env.step)  # a fresh jit: these traces fail before compiling
  with pytest.raises(ValueError, match=r"action must have shape \(2,\)"):
    step(state, jnp.zeros(3))
  with pytest.raises(ValueError, match="vmap"):
    step(state, jnp.zeros((4, 2)))
  with pytest.raises(ValueError, match="action"):
    step(state, jnp.zeros(()))
  w = envcache.wrapped("PointGoal0", SHORT_EPISODE)
  batch = w.reset(jax.random.split(KEY, NUM_ENVS))
  with pytest.raises(ValueError, match="action"):
    jax.jit(w.env.step)(batch, jnp.zeros((NUM_ENVS, 3)))


def test_non_finite_actions_act_as_zero_and_out_of_range_is_clipped(envcache):
  c = envcache.get("PointGoal0")
  state = c.step(c.reset(KEY), jnp.array([1.0, 1.0]))  # moving, so zero is not "rest"

  def same(a, b):
    np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs))
    np.testing.assert_array_equal(np.asarray(a.data.qpos), np.asarray(b.data.qpos))
    np.testing.assert_array_equal(np.asarray(a.data.qvel), np.asarray(b.data.qvel))

  zero = c.step(state, jnp.zeros(2))
  for bad in ([np.nan, np.nan], [np.inf, -np.inf], [np.nan, np.inf]):
    s = c.step(state, jnp.array(bad, jnp.float32))
    assert float_leaves_finite(s) and not bool(s.terminated)
    same(s, zero)
  half = c.step(state, jnp.array([np.nan, 0.7]))
  same(half, c.step(state, jnp.array([0.0, 0.7])))
  same(c.step(state, jnp.array([5.0, -9.0])), c.step(state, jnp.array([1.0, -1.0])))


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e10, 1e5])  # 1e5: finite, MuJoCo silent
def test_physics_blow_up_ends_the_episode_with_a_flag(bad, envcache):
  c = envcache.get("PointGoal0")
  state = c.reset(KEY)
  broken = state.replace(data=state.data.replace(qvel=state.data.qvel.at[0].set(bad)))
  s = c.step(broken, jnp.zeros(2))
  assert bool(s.info["physics_error"]) and bool(s.terminated) and not bool(s.truncated)
  assert float(s.reward) == -10.0 and float(s.cost) == 1.0
  assert float(s.metrics["cost/exception"]) == 1.0
  # What comes back is finite: a learner can store it without NaN reaching its targets.
  assert float_leaves_finite(s), "non-finite state after a physics error"
  assert float(jnp.max(jnp.abs(s.data.qvel))) <= envs_base.MAX_ABS_QVEL
  assert float(jnp.max(jnp.abs(s.obs))) < 1e3, "a blown-up state's observation came back"
  ok = c.step(state, jnp.zeros(2))
  assert not bool(ok.info["physics_error"]) and not bool(ok.terminated)


def test_physics_blow_up_does_not_poison_the_batch(envcache):
  c = envcache.wrapped("PointGoal0", SHORT_EPISODE)
  state = c.reset(jax.random.split(KEY, NUM_ENVS))
  action = jnp.tile(jnp.array([[1.0, 0.3]]), (NUM_ENVS, 1))
  clean = c.step(state, action)
  qvel = state.data.qvel.at[1, 0].set(jnp.nan)
  dirty = c.step(state.replace(data=state.data.replace(qvel=qvel)), action)
  others = np.array([i for i in range(NUM_ENVS) if i != 1])
  # The other envs are bit-identical to a clean step (compared on the host: an eager
  # device op per leaf and env would compile a program for each).
  host_clean, host_dirty = jax.device_get((clean, dirty))
  for a, b in zip(jax.tree.leaves(host_clean), jax.tree.leaves(host_dirty)):
    np.testing.assert_array_equal(np.asarray(a)[others], np.asarray(b)[others])
  assert bool(dirty.terminated[1]) and not bool(dirty.truncated[1])
  assert float(dirty.metrics["cost/exception"][1]) == 1.0 and float(dirty.reward[1]) == -10
  assert not bool(jnp.any(dirty.terminated[others]))
  # Env 1 was auto-reset to a fresh finite episode; its final observation is finite too.
  assert int(dirty.info["steps"][1]) == 0 and int(dirty.info["final_length"][1]) == 1
  assert float_leaves_finite(dirty)
  nxt = c.step(dirty, action)
  assert not bool(jnp.any(nxt.terminated)) and float_leaves_finite(nxt)
