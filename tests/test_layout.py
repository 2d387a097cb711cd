"""Layout sampling (spec §8): keepouts over thousands of layouts, bounded retries."""

from __future__ import annotations

import signal
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import layout as layout_lib

NUM_LAYOUTS = 2000


class _Timeout:
  """Fails (instead of hanging the suite) if the block runs longer than `seconds`."""

  def __init__(self, seconds: int):
    self.seconds = seconds

  def __enter__(self):
    def handler(signum, frame):
      raise TimeoutError(f"did not finish within {self.seconds} s")
    self._old = signal.signal(signal.SIGALRM, handler)
    signal.alarm(self.seconds)

  def __exit__(self, *exc):
    signal.alarm(0)
    signal.signal(signal.SIGALRM, self._old)


def _violations(plan, xy: np.ndarray) -> np.ndarray:
  """`[L]` how far each layout `xy: [L, M, 2]` breaks its worst keepout pair (<= 0: none)."""
  ko = plan.keepouts.astype(np.float64)
  d = np.linalg.norm(xy[:, :, None, :] - xy[:, None, :, :], axis=-1)
  need = ko[:, None] + ko[None, :]
  off_diag = ~np.eye(plan.size, dtype=bool)
  return (need - d)[:, off_diag].max(axis=1)


def _positions(plan, lays) -> np.ndarray:
  return np.asarray(jax.vmap(lambda l: layout_lib.layout_to_positions(plan, l))(lays))


# Button1/2 accept ~2% of whole-layout tries, and a vmapped sampler runs until the
# unluckiest env of the batch succeeds, so a full-sampler batch of them is kept small;
# the raw-try check below still covers thousands of their layouts.
FULL_BATCH = {"PointButton1": 64, "PointButton2": 64}


# Layouts do not depend on the robot, except the Car's smaller Push box (spec §2).
@pytest.mark.parametrize("name", [n for n in envs.names() if n.startswith("Point")]
                         + ["CarPush2"])
def test_keepouts_hold_over_many_layouts(name, envcache):
  env = envcache.env(name)
  cfg, plan = env.cfg, env.plan
  n = FULL_BATCH.get(name, NUM_LAYOUTS)
  keys = jax.random.split(jax.random.PRNGKey(7), n)
  lays, ok = jax.jit(jax.vmap(env.sample_layout))(keys)
  assert bool(jnp.all(ok)), f"{name}: {int(jnp.sum(~ok))} of {n} layouts failed"
  xy = _positions(plan, lays)
  ko = plan.keepouts.astype(np.float64)
  assert xy.shape == (n, plan.size, 2)
  worst = _violations(plan, xy).max()
  assert worst <= 1e-5, f"{name}: keepout violated by {worst:.4f}"
  # Each entry lies in the extents shrunk by its own keepout.
  assert np.all(np.abs(xy) <= (cfg.extents - ko)[None, :, None] + 1e-5)

  # Consequences the spec names: the robot never starts inside a hazard, and in the
  # Goal task the goal is at least 0.705 m from the robot.
  robot = xy[:, 0]
  if cfg.hazards:
    hz = np.asarray(lays.hazards_xy)
    assert np.linalg.norm(hz - robot[:, None], axis=-1).min() > cfg.hazard_size
  if cfg.task == "Goal":
    gd = np.linalg.norm(np.asarray(lays.goal_xy)[:, 0] - robot, axis=-1)
    assert gd.min() >= 0.705 - 1e-5

  # Layouts are random: positions spread over the area, yaws over [0, 2 pi).
  assert np.std(robot, axis=0).min() > 0.1 * cfg.extents
  yaw = np.asarray(lays.robot_yaw)
  assert yaw.min() >= 0 and yaw.max() < 2 * np.pi and np.std(yaw) > 1.0
  if cfg.task == "Button":
    counts = np.bincount(np.asarray(lays.goal_button), minlength=cfg.buttons)
    assert counts.shape == (cfg.buttons,) and counts.min() > 0


@pytest.mark.envs("PointButton1", "PointGoal2", "PointPush2", "PointButton2")
def test_one_try_ok_flag_is_exactly_the_keepout_check(env_name, envcache):
  """Thousands of single whole-layout tries: `ok` holds iff every keepout holds."""
  plan = envcache.env(env_name).plan
  draw = jax.jit(jax.vmap(lambda k: layout_lib.sample_positions(
      k, plan, placement_tries=100, layout_tries=1)))
  xy, ok = draw(jax.random.split(jax.random.PRNGKey(3), 4000))
  ok = np.asarray(ok)
  worst = _violations(plan, np.asarray(xy))
  assert np.all(worst[ok] <= 1e-5), f"{env_name}: accepted a layout breaking a keepout"
  assert np.all(worst[~ok] > 0), f"{env_name}: rejected a layout that respects keepouts"
  assert ok.sum() >= 40  # many accepted layouts were checked


def test_sampler_is_bounded_and_flags_an_impossible_config(envcache):
  """Huge keepouts: the JAX sampler stops after its retries and reports failure."""
  # Hazards drawn in [-0.5, 0.5]^2 (extents 1.5 shrunk by the keepout) can never be
  # 2 m apart.
  env = envcache.env("PointGoal1", hazard_keepout=1.0)
  with _Timeout(120):
    t0 = time.time()
    lay, ok = jax.jit(env.sample_layout)(jax.random.PRNGKey(0))
    jax.block_until_ready(ok)
  assert not bool(ok)
  assert time.time() - t0 < 120
  # The same bound holds with very few tries, under vmap, for every env of the batch.
  small = envcache.env("PointGoal1", hazard_keepout=1.0, placement_tries=3, layout_tries=2)
  with _Timeout(60):
    _, oks = jax.jit(jax.vmap(small.sample_layout))(jax.random.split(jax.random.PRNGKey(1), 64))
  assert not bool(jnp.any(oks))


def test_failed_layout_truncates_the_episode(envcache):
  """A failed resample at reset truncates (does not terminate) the episode."""
  # A robot keepout of 1 m in extents of 1 m pins the robot to the centre, and no goal
  # in [-0.695, 0.695]^2 is 1.305 m from it.
  failing = envcache.env("PointGoal0", robot_keepout=1.0)
  c = envcache.get("PointGoal0")  # same shapes: its compiled step takes the state
  with _Timeout(180):
    state = jax.jit(failing.reset)(jax.random.PRNGKey(0))
    assert bool(state.info["layout_failed"])
    # (Not on the goal, which would be a success whose resample fails: a termination.)
    assert float(jnp.linalg.norm(state.info["goal_xy"])) > c.env.cfg.goal_size
    nxt = c.step(state, jnp.zeros(c.env.action_size))
  assert bool(nxt.truncated) and not bool(nxt.terminated)
  assert bool(jnp.all(jnp.isfinite(nxt.obs)))
  # A good layout does not truncate.
  good = c.step(c.reset(jax.random.PRNGKey(0)), jnp.zeros(c.env.action_size))
  assert not bool(good.truncated) and not bool(good.info["layout_failed"])
