"""The ICM curiosity module: normalised intrinsic reward, novelty ranking, the off switch."""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.sgawp import curiosity as icm
from sgawp_jax import learners
from sgawp_jax.learners.buffer import Transition
from sgawp_jax.sgawp.config import CuriosityConfig

SPEC = learners.Spec(obs_size=6, action_size=2)
B = 64


def _batch(key: jax.Array, novel: bool = False) -> Transition:
  """Known dynamics `s' = s + 0.5 [a, a, a]`; `novel` gives unrelated next states."""
  k1, k2, k3 = jax.random.split(key, 3)
  obs = jax.random.normal(k1, (B, SPEC.obs_size))
  action = jax.random.uniform(k2, (B, SPEC.action_size), minval=-1, maxval=1)
  next_obs = obs + 0.5 * jnp.tile(action, (1, 3))
  if novel:
    next_obs = 3.0 * jax.random.normal(k3, next_obs.shape)
  z = jnp.zeros((B,))
  return Transition(obs=obs, action=action, reward=z, cost=z, next_obs=next_obs,
                    terminated=z.astype(bool), truncated=z.astype(bool),
                    policy=z.astype(jnp.int8))


def _run(state: icm.CuriosityState, updates: int, seed: int) -> icm.CuriosityState:
  body = lambda s, k: (icm.update(s, _batch(k))[0], None)
  return jax.jit(lambda s: jax.lax.scan(
      body, s, jax.random.split(jax.random.PRNGKey(seed), updates))[0])(state)


def _trained(config: CuriosityConfig, updates: int = 300) -> icm.CuriosityState:
  return _run(icm.init(jax.random.PRNGKey(0), SPEC, config), updates, seed=1)


def test_no_intrinsic_reward_before_the_first_update():
  state = icm.init(jax.random.PRNGKey(0), SPEC, CuriosityConfig())
  np.testing.assert_array_equal(icm.intrinsic_reward(state, _batch(jax.random.PRNGKey(2))), 0.0)


@pytest.mark.parametrize("jit", [False, True])
def test_normalised_reward_has_mean_scale_and_ranks_novel_transitions_higher(jit):
  cfg = CuriosityConfig(scale=0.02)
  state = _trained(cfg)
  # Freeze the model (lr 0) so the error is stationary and the running mean catches up
  # (0.99^400: 2% of the earlier, larger errors left in it).
  frozen = _run(state.replace(config=dataclasses.replace(cfg, lr=0.0)), 400, seed=7)
  np.testing.assert_array_equal(jax.tree.leaves(frozen.params)[0], jax.tree.leaves(state.params)[0])
  state = frozen.replace(config=cfg)
  fn = jax.jit(icm.intrinsic_reward) if jit else icm.intrinsic_reward
  seen = fn(state, _batch(jax.random.PRNGKey(3)))
  novel = fn(state, _batch(jax.random.PRNGKey(3), novel=True))
  # On the training distribution the mean is `scale` (up to batch noise); unseen
  # dynamics score much higher.
  assert 0.8 * cfg.scale < float(seen.mean()) < 1.25 * cfg.scale, float(seen.mean())
  assert float(novel.mean()) > 5 * float(seen.mean())
  assert bool(jnp.all(seen >= 0))


def test_raw_reward_is_scale_times_the_forward_error():
  cfg = CuriosityConfig(scale=0.5, normalize=False)
  state = _trained(cfg, updates=20)
  batch = _batch(jax.random.PRNGKey(4))
  forward, _ = icm._errors(state.params, state, batch)
  np.testing.assert_allclose(icm.intrinsic_reward(state, batch), 0.5 * forward, rtol=1e-6)


def test_running_mean_is_bias_corrected():
  cfg = CuriosityConfig(norm_rate=0.01)
  state = icm.init(jax.random.PRNGKey(0), SPEC, cfg)
  state, m = icm.update(state, _batch(jax.random.PRNGKey(5)))
  # After one update the corrected mean is exactly that update's batch error.
  np.testing.assert_allclose(icm.mean_error(state), m["icm_forward"], rtol=1e-5)


def test_update_traces_once_and_off_switch_is_a_no_op():
  state = icm.init(jax.random.PRNGKey(0), SPEC, CuriosityConfig())
  upd = jax.jit(chex.assert_max_traces(icm.update, n=1))
  for i in range(3):
    state, _ = upd(state, _batch(jax.random.PRNGKey(10 + i)))
  assert int(state.updates) == 3
  off = icm.init(jax.random.PRNGKey(0), SPEC, CuriosityConfig(enabled=False))
  new, _ = icm.update(off, _batch(jax.random.PRNGKey(6)))
  assert new is off
  np.testing.assert_array_equal(icm.intrinsic_reward(off, _batch(jax.random.PRNGKey(6))), 0.0)


@pytest.mark.parametrize("bad", [dict(norm_rate=0.0), dict(norm_rate=1.5), dict(scale=-1.0),
                                 dict(forward_weight=2.0)])
def test_bad_config_raises(bad):
  with pytest.raises(ValueError, match="curiosity"):
    icm.init(jax.random.PRNGKey(0), SPEC, dataclasses.replace(CuriosityConfig(), **bad))
