"""Gremlins: bodies welded to a circling mocap, in the default scene as in Safety-Gym's.

The default scene simulates the gremlins within reach (contact slots) as light boxes on
planar joints welded to their mocaps; the others follow the undisturbed welded track
(`envs.objects.gremlin_steady_state`). These tests hold both against the original
scene's free welded gremlin (C MuJoCo, `scene="original"`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

from envs import objects
from conftest import make_layout

KEY = jax.random.PRNGKey(0)
STILL = jnp.zeros(2)


def _run(c, state, action, steps):
  out = []
  for _ in range(steps):
    state = c.step(state, action)
    out.append(state)
  return out


def test_the_off_slot_track_is_where_the_original_gremlin_goes(envcache):
  """Far from the robot, every gremlin of both scenes settles onto the steady track, and
  the track is the original free gremlin's own path (lag measured, not assumed)."""
  spots = [[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]
  yaws = [0.3, -1.0, 2.0, 0.0]
  got = {}
  lag = envcache.env("PointButton1", backend="mujoco", scene="mjx").scene.gremlin_lag
  for scene in ("mjx", "original"):
    c = envcache.get("PointButton1", backend="mujoco", scene=scene)
    lay = make_layout(c.env, robot_xy=(0.0, 0.0), gremlins_xy=spots, gremlins_yaw=yaws)
    states = _run(c, c.reset_to(KEY, lay), STILL, 150)  # 3 s of sim time
    s = states[-1]
    want, want_v = objects.gremlin_steady_state(
        jnp.asarray(spots, jnp.float32), jnp.asarray(yaws, jnp.float32), s.data.time,
        c.env.cfg.gremlin_travel, 2 * c.env.cfg.gremlin_size, lag)
    got[scene] = np.asarray(s.info["gremlin_qpos"])
    np.testing.assert_allclose(got[scene][:, :3], np.asarray(want)[:, :3], atol=2e-3,
                               err_msg=scene)
    np.testing.assert_allclose(np.abs(got[scene][:, 3:]), np.abs(np.asarray(want)[:, 3:]),
                               atol=1e-3, err_msg=scene)  # the layout's yaw, upright
    np.testing.assert_allclose(np.asarray(s.info["gremlin_qvel"])[:, :2],
                               np.asarray(want_v)[:, :2], atol=5e-3, err_msg=scene)
  np.testing.assert_allclose(got["mjx"], got["original"], atol=2e-3)
  assert -0.05 < lag[1] < -0.01 and abs(lag[0]) < 0.01  # it trails its mocap


@pytest.mark.parametrize("robot_y", [0.0, 0.1])
def test_a_gremlin_sweeping_into_a_still_robot_pushes_it_as_the_original(envcache, robot_y):
  """The robot waits on the gremlin's circle: in both scenes the gremlin hits it on the
  same step and shoves it the same way (a mocap box only pushed it out of penetration)."""
  paths, contact = {}, {}
  for scene in ("mjx", "original"):
    c = envcache.get("PointButton1", backend="mujoco", scene=scene)
    # Circle of radius 0.35 round (0.5, 0): at t = 0 the mocap is at (0.5, 0.35), moving
    # +x; a quarter turn (1.6 s) later it reaches (0.85, 0): the robot head-on, or 0.1 off.
    lay = make_layout(c.env, robot_xy=(0.85, robot_y), robot_yaw=0.0,
                      gremlins_xy=[[0.5, 0.0]], gremlins_yaw=[0.0])
    states = _run(c, c.reset_to(KEY, lay), STILL, 120)
    paths[scene] = np.array([np.asarray(s.data.qpos[:2]) for s in states])
    contact[scene] = np.array([float(s.metrics["cost/gremlins"]) > 0 for s in states])
  first = {k: int(np.argmax(v)) for k, v in contact.items()}
  assert contact["original"].any() and abs(first["mjx"] - first["original"]) <= 1, first
  n = {k: int(v.sum()) for k, v in contact.items()}  # measured: 67 vs 68, 65 vs 71
  assert abs(n["mjx"] - n["original"]) <= 0.1 * n["original"], n  # mocap box: 72 vs 68, 15 vs 71
  shove = np.linalg.norm(paths["original"][-1] - paths["original"][0])
  assert shove > 0.1  # the set-up does push the robot
  err = np.max(np.linalg.norm(paths["mjx"] - paths["original"], axis=-1))
  assert err < 0.1 * shove, (err, shove)  # measured 0.05; the mocap box: 0.28, 0.71


@pytest.mark.slow
@pytest.mark.parametrize("target", ["gremlin", "goal"])
def test_a_scripted_controller_pays_the_same_cost_in_both_scenes(target):
  """A controller that drives at the nearest gremlin (or at the goal button), ignoring
  every cost, on PointButton1 from the same reset keys in both scenes: each cost term's
  steps per episode agree within 15 % or 2 standard errors of the gap (100 episodes)."""
  import os, sys  # pylint: disable=g-import-not-at-top,multiple-imports
  sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "experiments"))
  import scene_fidelity  # pylint: disable=g-import-not-at-top
  res = scene_fidelity.scripted("PointButton1", 100, 1000, target)
  for term in ("cost", "cost/gremlins", "cost/buttons", "cost/hazards"):
    (a, sa), (b, sb) = res["mjx"][term], res["original"][term]
    gap, se = abs(a - b), float(np.hypot(sa, sb))
    assert gap <= max(0.15 * b, 2 * se), (term, a, sa, b, sb)


def test_active_set_equals_the_full_scene_on_everything_the_task_reads():
  """`step_batch` (robot-only model where nothing is in reach, gremlins out of reach onto
  their track) against `vmap(step_single)` (the full scene for every env), 30 steps with
  a gremlin next to the robot in half the envs: observations, rewards, costs, the info
  and the robot's state are bitwise equal; only the slot bodies' own qpos/qvel differ,
  which the next step reloads from the info."""
  env = envs.make("PointButton1", backend="mujoco")
  state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 16))
  gq = state.info["gremlin_qpos"]
  gq = gq.at[:8, 0, :2].set(state.data.qpos[:8, :2] + jnp.array([0.25, 0.0]))
  state = state.replace(info=dict(state.info, gremlin_qpos=gq))
  a = jax.random.uniform(jax.random.PRNGKey(4), (16, 2), minval=-1, maxval=1)
  batched, full = jax.jit(env.step_batch), jax.jit(jax.vmap(env.step_single))
  b = f = state
  touched = 0.0
  for _ in range(30):
    b, f = batched(b, a), full(f, a)
    touched += float(jnp.sum(b.metrics["cost/gremlins"]))
    for x, y in zip(jax.tree.leaves((b.obs, b.reward, b.cost, b.metrics, b.info)),
                    jax.tree.leaves((f.obs, f.reward, f.cost, f.metrics, f.info))):
      np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    nq, nv = env.scene.robot_qpos.size, env.scene.robot_qvel.size
    np.testing.assert_array_equal(np.asarray(b.data.qpos[:, :nq]), np.asarray(f.data.qpos[:, :nq]))
    np.testing.assert_array_equal(np.asarray(b.data.qvel[:, :nv]), np.asarray(f.data.qvel[:, :nv]))
  assert touched > 0  # the set-up does bring gremlins into contact
