"""The batched active-set step (`SafetyEnv.step_batch`) against `vmap(env.step)`.

`step_batch` steps every env with the robot-only model and re-runs the full scene only
for envs with an object in reach (or a slot object moving). Both paths are MJX in
float32, so they agree up to rounding, which the Point yaw servo's chatter amplifies
over many steps (docs/deviations.md): the comparisons use a few steps.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

N = 8
STEPS = 5


# Robot -> (start yaw facing +x, action that drives it forward). Point drives along body
# +x; the Car along body -y (its wheels turn about x), so yaw +pi/2 points -y at +x.
DRIVE = {"Point": (0.0, [1.0, 0.0]), "Car": (np.pi / 2, [1.0, 1.0])}


# The Car's MJX programs take ~100 s to compile here, so its case runs under -m slow (the
# C-MuJoCo backend's own active set, the Car's CPU default, is checked against its full
# scene in tests/test_mujoco_backend.py).
@pytest.fixture(scope="module",
                params=["PointGoal1", pytest.param("CarGoal1", marks=pytest.mark.slow)])
def setup(request):
  env = envs.make(request.param)
  keys = jax.random.split(jax.random.PRNGKey(3), N)
  state = jax.jit(jax.vmap(env.reset))(keys)
  # Envs 0-3: robot 0.3 m behind the vase, facing it; envs 4-7 stay where they were.
  yaw, drive = DRIVE[env.cfg.robot]
  vase = state.info["vase_qpos"][:, 0, :2]
  start = jax.vmap(lambda xy: env.robot.init_qpos(env.mj_model.qpos0[env.scene.robot_qpos],
                                                  xy, jnp.float32(yaw)))(
      vase[:4] - jnp.array([0.3, 0.0]))
  qpos = state.data.qpos.at[:4, :start.shape[1]].set(start)
  state = state.replace(data=state.data.replace(qpos=qpos))
  action = jnp.tile(jnp.array([drive]), (N, 1))
  full = jax.jit(jax.vmap(env.step_single))
  from conftest import _traced_once  # pylint: disable=g-import-not-at-top
  batch = jax.jit(_traced_once(env.step_batch, f"step_batch_{request.param}"))
  return env, state, action, full, batch


def _run(step, state, action, steps=STEPS):
  out = []
  for _ in range(steps):
    state = step(state, action)
    out.append(state)
  return out


def test_near_flags_the_envs_next_to_a_vase(setup):
  env, state, action, _, _ = setup
  data, aux = jax.vmap(env._pre_physics)(state, action)  # pylint: disable=protected-access
  need = jax.vmap(env.physics.near)(data, aux["gremlin_xy"], state.info)
  assert np.asarray(need[:4]).all()
  # Beyond robot radius + vase half-diagonal + one step's reach, a vase is out of reach.
  reach = env.robot.radius + env.cfg.vase_size * np.sqrt(2) + env.robot.reach_margin
  far = np.linalg.norm(np.asarray(state.info["vase_qpos"][4:, 0, :2] - state.data.qpos[4:, :2]),
                       axis=-1) > reach + 0.01
  assert (~np.asarray(need[4:]))[far].all()


@pytest.mark.slow  # MJX's active set (~1 min of compiles); the C backend's: test_mujoco_backend
def test_step_batch_matches_vmapped_step(setup):
  env, state, action, full, batch = setup
  # The Car bumps the 8e-6 kg vase, which springs off: the vase's path is ill-conditioned.
  # A full-scene call for 1 env and for 8 round differently (2e-8 m after two steps), and
  # in the third step that gap became 5e-3 m in the vase's position and a flipped contact
  # (4 contacts against 0) under the suite's XLA flags, while the robots stayed within
  # 4e-5 m. So the Car's vases are compared over the first two steps (in which they are
  # already pushed), its robots over all of them; Point's push is well-conditioned.
  vase_steps = STEPS if env.cfg.robot == "Point" else 2
  for t, (a, b) in enumerate(zip(_run(full, state, action), _run(batch, state, action))):
    np.testing.assert_allclose(a.data.qpos[:, :2], b.data.qpos[:, :2], atol=1e-3)
    # The reward is the change in goal distance: the robots' gap (the Car's grows to
    # ~3e-4 m after five steps of vase bumps).
    np.testing.assert_allclose(a.reward, b.reward,
                               atol=1e-4 if env.cfg.robot == "Point" else 1e-3)
    np.testing.assert_array_equal(a.cost, b.cost)
    if t < vase_steps:
      np.testing.assert_allclose(a.info["vase_qpos"][..., :2], b.info["vase_qpos"][..., :2],
                                 atol=1e-3)
      np.testing.assert_array_equal(a.metrics["cost/vases_contact"],
                                    b.metrics["cost/vases_contact"])
  # The pushed vases did move: the full scene ran for those envs.
  moved = np.linalg.norm(np.asarray(b.info["vase_qpos"][:4, 0, :2]
                                    - state.info["vase_qpos"][:4, 0, :2]), axis=-1)
  assert moved.max() > 0.0


@pytest.mark.slow  # MJX's active set (~1 min of compiles); the C backend's: test_mujoco_backend
def test_chunk_size_does_not_change_the_result(setup):
  env, state, action, _, batch = setup
  data, aux = jax.vmap(env._pre_physics)(state, action)  # pylint: disable=protected-access
  need = jax.vmap(env.physics.near)(data, aux["gremlin_xy"], state.info)
  # The default chunk at N=8 is 1; 3 does not divide 8, so padded chunks are dropped.
  three = jax.jit(functools.partial(env.physics.step_batch, chunk=3))(
      data, aux["gremlin_xy"], need)
  one = batch(state, action).data
  if env.cfg.robot == "Car":
    # A vase the Car strikes this step (8e-6 kg, springing off) takes the chunks' float32
    # rounding gap to 1.1e-3 m (measured); the robot's state stays within the bounds.
    rq, rv = env.scene.robot_qpos, env.scene.robot_qvel
    np.testing.assert_allclose(one.qpos[:, rq], three.qpos[:, rq], atol=1e-5)
    np.testing.assert_allclose(one.qvel[:, rv], three.qvel[:, rv], atol=1e-4)
    np.testing.assert_allclose(one.qpos, three.qpos, atol=5e-3)
    return
  np.testing.assert_allclose(one.qpos, three.qpos, atol=1e-5)
  np.testing.assert_allclose(one.qvel, three.qvel, atol=1e-4)
