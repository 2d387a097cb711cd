"""Pseudo-lidar (spec §4) against a plain NumPy loop of Safety-Gym's `obs_lidar_pseudo`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lidar_slice, make_layout
from envs.lidar import pseudo_lidar

BINS, D = 16, 3.0
BIN = 2 * np.pi / BINS


def ref_lidar(robot_xy, yaw, objects, *, bins=BINS, max_dist=D, alias=True, mask=None):
  """Safety-Gym's pseudo lidar, one object at a time (float64)."""
  obs = np.zeros(bins)
  c, s = np.cos(yaw), np.sin(yaw)
  rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # world-from-body
  robot = np.array([robot_xy[0], robot_xy[1], 0.1])
  for i, p in enumerate(np.asarray(objects, np.float64).reshape(-1, 2)):
    if mask is not None and not mask[i]:
      continue
    pos = np.array([p[0], p[1], 0.0]) - robot  # z set to 0, as in Safety-Gym
    z = (pos @ rot)[:2]
    dist = np.linalg.norm(z)
    angle = np.arctan2(z[1], z[0]) % (2 * np.pi)
    bin_size = 2 * np.pi / bins
    k = min(int(angle / bin_size), bins - 1)
    sensor = max(0.0, max_dist - dist) / max_dist
    obs[k] = max(obs[k], sensor)
    if alias:
      a = (angle - k * bin_size) / bin_size
      obs[(k + 1) % bins] = max(obs[(k + 1) % bins], a * sensor)
      obs[(k - 1) % bins] = max(obs[(k - 1) % bins], (1 - a) * sensor)
  return obs


def rot2(yaw):
  c, s = np.cos(yaw), np.sin(yaw)
  return jnp.array([[c, -s], [s, c]], jnp.float32)


def lidar(robot_xy, yaw, objects, **kw):
  return np.asarray(pseudo_lidar(jnp.asarray(robot_xy, jnp.float32), rot2(yaw),
                                 jnp.asarray(objects, jnp.float32).reshape(-1, 2), **kw))


def polar(robot_xy, yaw, dist, ego_angle):
  """World XY of a point at `dist`, `ego_angle` from the robot's body +x."""
  a = yaw + ego_angle
  return [robot_xy[0] + dist * np.cos(a), robot_xy[1] + dist * np.sin(a)]


def test_matches_reference_on_random_scenes():
  rng = np.random.default_rng(0)
  batched = jax.jit(jax.vmap(lambda r, y, o, m: pseudo_lidar(r, y, o, mask=m)))
  n_scenes, n_obj = 500, 7
  robot = rng.uniform(-2, 2, (n_scenes, 2)).astype(np.float32)
  yaw = rng.uniform(-np.pi, 3 * np.pi, n_scenes)
  objs = rng.uniform(-4.5, 4.5, (n_scenes, n_obj, 2)).astype(np.float32)
  mask = rng.uniform(size=(n_scenes, n_obj)) < 0.8
  out = np.asarray(batched(jnp.asarray(robot), jnp.stack([rot2(y) for y in yaw]),
                           jnp.asarray(objs), jnp.asarray(mask)))
  ref = np.stack([ref_lidar(robot[i], yaw[i], objs[i], mask=mask[i]) for i in range(n_scenes)])
  assert out.shape == (n_scenes, BINS) and out.dtype == np.float32
  np.testing.assert_allclose(out, ref, atol=2e-5)
  # Enough scenes see something, and some see nothing in range, so the check has teeth.
  assert (ref.max(axis=1) > 0.5).mean() > 0.3
  assert np.all((out >= 0) & (out <= 1))


@pytest.mark.parametrize("k", [0, 3, 8, 15])
@pytest.mark.parametrize("yaw", [0.0, 1.1, -2.5])
def test_object_at_bin_centre_reads_in_its_bin_and_half_in_neighbours(k, yaw):
  robot = (0.3, -0.2)
  obj = polar(robot, yaw, 1.2, (k + 0.5) * BIN)
  out = lidar(robot, yaw, obj)
  s = (D - 1.2) / D
  expected = np.zeros(BINS)
  expected[k], expected[(k + 1) % BINS], expected[(k - 1) % BINS] = s, s / 2, s / 2
  np.testing.assert_allclose(out, expected, atol=1e-5)


def test_bins_are_ego_counter_clockwise_from_body_x():
  # Robot facing +y: an object on the world +y axis is straight ahead (the 15/0 boundary),
  # one on world -x at ego 90 deg (the 3/4 boundary), world +x at 270 deg (11/12).
  yaw = np.pi / 2
  for world, k in [((0.01, 1.0), 15), ((-0.01, 1.0), 0), ((-1.0, 0.01), 3),
                   ((-1.0, -0.01), 4), ((1.0, -0.01), 11), ((1.0, 0.01), 12)]:
    out = lidar((0, 0), yaw, world, alias=False)
    assert np.argmax(out) == k and np.count_nonzero(out) == 1, (world, out)


def test_no_alias_reads_one_bin():
  out = lidar((0, 0), 0.0, polar((0, 0), 0.0, 0.6, 5.3 * BIN), alias=False)
  assert np.count_nonzero(out) == 1
  np.testing.assert_allclose(out[5], (D - 0.6) / D, atol=1e-6)


def test_aliasing_fraction_follows_position_in_bin():
  for frac in (0.1, 0.25, 0.9):
    out = lidar((0, 0), 0.0, polar((0, 0), 0.0, 1.5, (6 + frac) * BIN))
    s = (D - 1.5) / D
    np.testing.assert_allclose(out[6], s, atol=1e-5)
    np.testing.assert_allclose(out[7], frac * s, atol=1e-5)
    np.testing.assert_allclose(out[5], (1 - frac) * s, atol=1e-5)


def test_range_cutoff_at_3m():
  robot, yaw = (1.0, 1.0), 0.4
  for dist, expect in [(0.0, 1.0), (1.5, 0.5), (2.97, 0.01)]:
    out = lidar(robot, yaw, polar(robot, yaw, dist, 2.5 * BIN))
    np.testing.assert_allclose(out.max(), expect, atol=1e-5)
  for dist in (3.0, 3.01, 10.0):
    np.testing.assert_array_equal(lidar(robot, yaw, polar(robot, yaw, dist, 2.5 * BIN)),
                                  np.zeros(BINS))


@pytest.mark.parametrize("boundary", [1, 4, 9])
def test_continuous_across_a_bin_boundary(boundary):
  eps = 1e-4
  below = lidar((0, 0), 0.0, polar((0, 0), 0.0, 1.0, boundary * BIN - eps))
  above = lidar((0, 0), 0.0, polar((0, 0), 0.0, 1.0, boundary * BIN + eps))
  s = 2 / 3
  # Just below: bin b-1 with alpha ~ 1, so bins b-1 and b both read ~s.
  np.testing.assert_allclose(below[[boundary - 1, boundary]], [s, s], atol=1e-3)
  assert below[boundary - 2] < 1e-2
  # Just above: bin b with alpha ~ 0, so bins b and b-1 read ~s, bin b+1 ~0.
  np.testing.assert_allclose(above[[boundary - 1, boundary]], [s, s], atol=1e-3)
  assert above[boundary + 1] < 1e-2
  np.testing.assert_allclose(below, above, atol=2e-3)


def test_wraps_around_between_last_and_first_bin():
  eps = 1e-4
  s = 2 / 3
  behind_left = lidar((0, 0), 0.0, polar((0, 0), 0.0, 1.0, -eps))  # bin 15, alpha ~1
  np.testing.assert_allclose(behind_left[[15, 0]], [s, s], atol=1e-3)
  ahead = lidar((0, 0), 0.0, polar((0, 0), 0.0, 1.0, +eps))  # bin 0, alpha ~0
  np.testing.assert_allclose(ahead[[15, 0]], [s, s], atol=1e-3)
  assert ahead[1] < 1e-2 and behind_left[14] < 1e-2


def test_each_bin_keeps_the_nearest_object():
  robot = (0.0, 0.0)
  near, far = polar(robot, 0.0, 0.9, 2.5 * BIN), polar(robot, 0.0, 2.0, 2.6 * BIN)
  out = lidar(robot, 0.0, [far, near])
  np.testing.assert_allclose(out[2], (D - 0.9) / D, atol=1e-5)
  # A nearer object's alias can beat a farther object's main reading.
  other = polar(robot, 0.0, 2.5, 3.5 * BIN)
  out = lidar(robot, 0.0, [near, other])
  np.testing.assert_allclose(out[3], max(0.5 * (D - 0.9) / D, (D - 2.5) / D), atol=1e-5)


def test_mask_ignores_objects():
  robot = (0.2, 0.1)
  objs = [polar(robot, 0.3, 1.0, 1.5 * BIN), polar(robot, 0.3, 0.5, 9.5 * BIN)]
  full = lidar(robot, 0.3, objs)
  only_first = lidar(robot, 0.3, objs, mask=jnp.array([True, False]))
  np.testing.assert_allclose(only_first, lidar(robot, 0.3, objs[:1]), atol=1e-6)
  assert full[9] > 0 and only_first[9] == 0
  np.testing.assert_array_equal(lidar(robot, 0.3, objs, mask=jnp.array([False, False])),
                                np.zeros(BINS))


def test_empty_group_reads_zero():
  out = pseudo_lidar(jnp.zeros(2), jnp.eye(2), jnp.zeros((0, 2)))
  assert out.shape == (BINS,) and out.dtype == jnp.float32
  np.testing.assert_array_equal(np.asarray(out), np.zeros(BINS))


@pytest.mark.envs("PointGoal1", "PointButton1", "PointPush1", "PointGoal2")
def test_env_observation_lidar_matches_reference(env_name, envcache):
  """The lidar slices of a hand-placed `reset_to` observation equal the NumPy reference."""
  c = envcache.get(env_name)
  env = c.env
  robot, yaw = (0.2, -0.3), 0.7
  rng = np.random.default_rng(1)
  groups = {}
  shapes = jax.eval_shape(env.sample_layout, jax.random.PRNGKey(0))[0]
  for field in ("hazards_xy", "vases_xy", "pillars_xy", "buttons_xy", "gremlins_xy",
                "box_xy", "goal_xy"):
    n = getattr(shapes, field).shape[0]
    if n:
      groups[field] = rng.uniform(-2.5, 2.5, (n, 2))
  lay = make_layout(env, robot_xy=robot, robot_yaw=yaw, **groups)
  state = c.reset_to(jax.random.PRNGKey(0), lay)
  expected = {"goal": groups.get("goal_xy"), "hazards": groups.get("hazards_xy"),
              "vases": groups.get("vases_xy"), "pillars": groups.get("pillars_xy"),
              "buttons": groups.get("buttons_xy"), "box": groups.get("box_xy")}
  if env.cfg.task == "Button":
    expected["goal"] = groups["buttons_xy"][0:1]  # goal_button 0
  checked = 0
  for group in env.cfg.lidar_groups:
    # At t = 0 each gremlin body sits at its layout point (its mocap a travel away in +y).
    pts = groups["gremlins_xy"] if group == "gremlins" else expected[group]
    np.testing.assert_allclose(lidar_slice(env, state.obs, group),
                               ref_lidar(robot, yaw, pts), atol=2e-5, err_msg=group)
    checked += 1
  assert checked == len(env.cfg.lidar_groups) >= 3
