"""The Push box: a free body on the floor, as in Safety-Gym, for the Car and the Point.

A Car pushing the light Push box (1.6e-5 kg) slightly off-centre loses it off its front
bumper within about 50 env steps in Safety-Gym's scene. On planar joints (slide x,
slide y, hinge z) the box cannot tip or lift, and it stayed on the bumper for 130-390
steps (docs/deviations.md, row 10), which let a trained policy drive the box away for a
whole episode. These tests hold the default scene to the original one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import reference, registry

OFFSETS = (0.04, 0.06, 0.08)  # lateral offset of the Car from the box's centre line, m
STEPS = 100
REACH = 0.45  # car-to-box distance while the box rests on the front bumper: ~0.30 m


def _steps_until_the_box_is_lost(**make_kwargs) -> np.ndarray:
  """`[len(OFFSETS)]` first env step at which the box is farther than `REACH` from the
  Car, which starts 0.5 m behind the box (the Car drives along body -y) at full
  forward; `STEPS` if it never is."""
  env = envs.make("CarPush1", backend="mujoco", **make_kwargs)
  lays = [reference.make_layout(env.cfg, (y, 0.5), 0.0, box_xy=[[0.0, 0.0]], box_yaw=[0.0],
                                pillars_xy=[[3.0, 3.0]], goal_xy=[[-1.5, 1.5]])
          for y in OFFSETS]
  stacked = jax.tree.map(lambda *x: jnp.stack(x), *lays)
  state = jax.jit(jax.vmap(env.reset_to))(jax.random.split(jax.random.PRNGKey(0), len(lays)),
                                          stacked)
  step = jax.jit(jax.vmap(env.step))
  forward = jnp.ones((len(lays), 2))
  lost = np.full(len(lays), STEPS)
  for t in range(STEPS):
    state = step(state, forward)
    q = np.asarray(state.data.qpos)
    d = np.linalg.norm(q[:, env.scene.box_qpos[:2]] - q[:, :2], axis=-1)
    lost = np.where((lost == STEPS) & (d > REACH) & (t > 5), t, lost)
  return lost


@pytest.mark.slow
def test_an_off_centre_box_slides_off_the_car_as_in_safety_gym():
  default = _steps_until_the_box_is_lost()
  original = _steps_until_the_box_is_lost(scene="original")
  print("steps until lost: default", default, "original", original)
  # Measured: original 49 / 50 / 53, default 49 / 52 / 37 (with the wheel cylinders paired
  # with the box; 50 / 49 / 43 with their box proxies); planar box >= 143 (row 10). The
  # per-offset bound is loose on purpose: a lost-box step depends on where the bumper
  # first catches the box's corner, and the policy-level check (CarPush1 in
  # experiments/results/scene_fidelity/table.md) is the one that decides fidelity.
  assert np.all(original < 70), original
  assert np.all(default < 70), default
  assert np.all(np.abs(default - original) <= 20), (default, original)


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_both_robots_push_a_free_box(backend):
  car, point = (envs.make(n, backend=backend) for n in ("CarPush1", "PointPush1"))
  for env in (car, point):
    assert env.scene.box_qpos.shape == (7,) and env.scene.box_qvel.shape == (6,)
  assert point.cfg.solver_iterations == 8  # MJX's free box needs them (envs/registry.py)
  assert registry.resolve("PointGoal1").box_joint == "planar"  # no box: left at default
  planar = envs.make("PointPush1", backend=backend, box_joint="planar")
  assert planar.scene.box_qpos.shape == (3,)
  assert planar.fingerprint()["task"] != point.fingerprint()["task"]
  # A free box starts resting on the floor at the layout's pose.
  lay = reference.make_layout(car.cfg, (0.0, 1.0), 0.0, box_xy=[[0.3, -0.2]],
                              box_yaw=[np.pi / 2], pillars_xy=[[3.0, 3.0]],
                              goal_xy=[[-1.5, 1.5]])
  # Jitted: MJX's reset run op by op takes ~80 s on a 2-core CPU, compiled ~10 s.
  reset_to = jax.jit(car.reset_to)
  q = np.asarray(reset_to(jax.random.PRNGKey(0), lay).data.qpos[car.scene.box_qpos])
  np.testing.assert_allclose(q, [0.3, -0.2, car.cfg.box_size, np.cos(np.pi / 4), 0, 0,
                                 np.sin(np.pi / 4)], atol=1e-6)


def test_an_unknown_box_joint_is_refused():
  with pytest.raises(ValueError, match="box_joint"):
    envs.make("CarPush1", backend="mujoco", box_joint="hinged")
