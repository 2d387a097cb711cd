"""The batched active-set step (`SafetyEnv.step_batch`) against `vmap(env.step)`.

`step_batch` steps every env with the robot-only model and re-runs the full scene only
for envs with an object in reach (or a slot object moving). Both paths are MJX in
float32, so they agree up to rounding, which the Point yaw servo's chatter amplifies
over many steps (docs/deviations.md): the comparisons use a few steps.
"""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

N = 8
STEPS = 5


@pytest.fixture(scope="module")
def setup():
  env = envs.make("PointGoal1")
  keys = jax.random.split(jax.random.PRNGKey(3), N)
  state = jax.jit(jax.vmap(env.reset))(keys)
  # Envs 0-3: robot 0.3 m behind the vase, facing it; envs 4-7 stay where they were.
  vase = state.info["vase_qpos"][:, 0, :2]
  qpos = state.data.qpos.at[:4, 0:2].set(vase[:4] - jnp.array([0.3, 0.0]))
  qpos = qpos.at[:4, 2].set(0.0)
  state = state.replace(data=state.data.replace(qpos=qpos))
  action = jnp.tile(jnp.array([[1.0, 0.0]]), (N, 1))
  full = jax.jit(jax.vmap(env.step))
  batch = jax.jit(chex.assert_max_traces(env.step_batch, n=1))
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
  # A robot at least 0.55 m from any vase (the reset keepouts) is out of reach.
  far = np.linalg.norm(np.asarray(state.info["vase_qpos"][4:, 0, :2] - state.data.qpos[4:, :2]),
                       axis=-1) > 0.4 + 0.01
  assert (~np.asarray(need[4:]))[far].all()


def test_step_batch_matches_vmapped_step(setup):
  env, state, action, full, batch = setup
  for a, b in zip(_run(full, state, action), _run(batch, state, action)):
    np.testing.assert_allclose(a.data.qpos[:, :2], b.data.qpos[:, :2], atol=1e-3)
    np.testing.assert_allclose(a.info["vase_qpos"][..., :2], b.info["vase_qpos"][..., :2],
                               atol=1e-3)
    np.testing.assert_allclose(a.reward, b.reward, atol=1e-4)
    np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_allclose(a.metrics["cost/vases_contact"], b.metrics["cost/vases_contact"])
  # The pushed vases did move: the full scene ran for those envs.
  moved = np.linalg.norm(np.asarray(b.info["vase_qpos"][:4, 0, :2]
                                    - state.info["vase_qpos"][:4, 0, :2]), axis=-1)
  assert moved.max() > 0.0


def test_chunk_size_does_not_change_the_result(setup):
  env, state, action, _, batch = setup
  data, aux = jax.vmap(env._pre_physics)(state, action)  # pylint: disable=protected-access
  need = jax.vmap(env.physics.near)(data, aux["gremlin_xy"], state.info)
  # The default chunk at N=8 is 1; 3 does not divide 8, so padded chunks are dropped.
  three = jax.jit(functools.partial(env.physics.step_batch, chunk=3))(
      data, aux["gremlin_xy"], need)
  one = batch(state, action).data
  np.testing.assert_allclose(one.qpos, three.qpos, atol=1e-5)
  np.testing.assert_allclose(one.qvel, three.qvel, atol=1e-4)
