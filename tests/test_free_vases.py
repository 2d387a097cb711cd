"""`vase_joint="free"`: the project scene's vase slots as Safety-Gym's free bodies on the
floor, on the C-MuJoCo backend, against the original scene (`envs.reference`)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import envs
from envs import reference as ref
from envs import registry

STEPS = 150


def _push(vase_joint: str):
  """The head-on push of docs/deviations.md row 6: robot at (-0.5, 0) full forward into a
  vase at (0, 0.05), yaw 0.3, in the project's scene and in the original one."""
  env = envs.make("PointGoal1", backend="mujoco", vase_joint=vase_joint)
  lay = ref.make_layout(env.cfg, (-0.5, 0.0), 0.0, vases_xy=[[0.0, 0.05]], vases_yaw=[0.3])
  acts = np.tile([1.0, 0.0], (STEPS, 1))
  return env, ref.mjx_batch_rollout(env, [lay], acts[None]), ref.reference_rollout(env.cfg, lay,
                                                                                   acts)


@pytest.fixture(name="free", scope="module")
def _free():
  return _push("free")


def test_free_vase_follows_the_original_push(free):
  env, out, r = free
  err = np.linalg.norm(out["vases_xy"][0, :, 0] - r["vases_xy"][:, 0], axis=-1)
  # Measured 4.7e-6 m over the 150 steps, where the free vase hops and slips off the robot
  # (with condim-3 pairs it ended 0.74 m from the original's, the planar vase 1.96 m).
  assert err.max() < 1e-3, err.max()
  for term in ("cost/vases_contact", "cost/vases_velocity"):  # measured 17 and 76 steps
    steps, ref_steps = int((out[term][0] > 0).sum()), int((r[term] > 0).sum())
    assert steps == ref_steps and steps > 0, (term, steps, ref_steps)
  assert env.physics.vase_speed_dims == 3  # |xvelp|, the hop's z speed included


def test_planar_vase_is_the_default_and_drifts_from_the_push():
  env, out, r = _push("planar")
  assert envs.make("PointGoal1", backend="mujoco").cfg.vase_joint == "planar"
  # The Car's vases are free on the C backend only; MJX keeps planar ones unless asked.
  assert registry.resolve("CarGoal2").vase_joint == "free"
  assert envs.make("CarGoal1", backend="mjx").cfg.vase_joint == "planar"
  assert envs.make("CarGoal1", backend="mjx", vase_joint="free").cfg.vase_joint == "free"
  assert registry.resolve("CarButton2").vase_joint == "planar"  # no vases: left at default
  assert env.physics.vase_speed_dims == 2 and env.scene.vase_qpos.shape == (1, 3)
  err = np.linalg.norm(out["vases_xy"][0, :, 0] - r["vases_xy"][:, 0], axis=-1)
  assert err[:50].max() < 0.1 and err.max() > 0.5, err.max()  # measured 0.032 and 1.96 m


def test_free_vases_state_and_fingerprint(free):
  env = free[0]
  planar = envs.make("PointGoal1", backend="mujoco")
  s = env.reset(jax.random.PRNGKey(7))
  assert env.scene.vase_qpos.shape == (1, 7) and env.scene.vase_qvel.shape == (1, 6)
  assert s.info["vase_qpos"].shape == (1, 7) and s.info["vase_qvel"].shape == (1, 6)
  q = np.asarray(s.info["vase_qpos"][0])
  np.testing.assert_allclose(q[2], env.cfg.vase_size - 4e-5, rtol=1e-6)  # on the floor
  np.testing.assert_allclose(np.linalg.norm(q[3:]), 1.0, rtol=1e-6)
  p = planar.reset(jax.random.PRNGKey(7))
  np.testing.assert_allclose(q[:2], np.asarray(p.info["vase_qpos"][0, :2]))  # same layout
  a, b = planar.fingerprint(), env.fingerprint()
  assert a["model"] != b["model"] and a["task"] != b["task"]
  with pytest.raises(ValueError, match="vase_joint must be 'planar' or 'free'"):
    registry.with_overrides(registry.resolve("PointGoal1"), vase_joint="hinge")
  assert registry.parse_overrides(["vase_joint=free", "vase_slots=0"]) == {
      "vase_joint": "free", "vase_slots": 0}
  with pytest.raises(ValueError, match="FIELD=VALUE"):
    registry.parse_overrides(["vase_joint"])


def test_free_vases_are_drawn_where_planar_ones_are(free):
  from sgawp_jax.analysis import render  # pylint: disable=g-import-not-at-top
  try:
    render.gl_backend()
  except render.RenderUnavailable as e:
    pytest.skip(f"no offscreen GL backend here ({e})")
  frames = []
  for env in (envs.make("PointGoal2", backend="mujoco"),
              envs.make("PointGoal2", backend="mujoco", vase_joint="free")):
    painter = render.Painter(env, 96, 128)
    frames.append(painter.frame(env.reset(jax.random.PRNGKey(3))).astype(float))
    painter.close()
  # The same layout: (x, y, yaw) and (x, y, z, quat) poses put the ten vases alike
  # (measured: identical frames; every vase drawn at yaw 0 instead differs by 0.28).
  assert np.abs(frames[0] - frames[1]).mean() < 0.05, np.abs(frames[0] - frames[1]).mean()
