"""Shared ring buffer: ring order, the keep filter, and sampling only written slots."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners import buffer as buf


def batch(values, obs_size=3, policy=0):
  v = jnp.asarray(values, jnp.float32)
  b = v.shape[0]
  return buf.Transition(obs=jnp.repeat(v[:, None], obs_size, 1), action=v[:, None],
                        reward=v, cost=jnp.zeros(b), next_obs=jnp.repeat(v[:, None], obs_size, 1),
                        terminated=jnp.zeros(b, bool), truncated=jnp.zeros(b, bool),
                        policy=jnp.full((b,), policy, jnp.int8))


def test_ring_wraps_and_size_saturates():
  s = buf.init(5, 3, 1)
  add = jax.jit(chex.assert_max_traces(buf.add, n=1))
  s = add(s, batch([1, 2, 3]), jnp.ones(3, bool))
  assert int(s.size) == 3 and int(s.insert) == 3
  s = add(s, batch([4, 5, 6]), jnp.ones(3, bool))
  assert int(s.size) == 5 and int(s.insert) == 1
  np.testing.assert_array_equal(s.data.reward, [6, 2, 3, 4, 5])  # oldest overwritten first


def test_filter_packs_kept_transitions_contiguously():
  s = buf.init(8, 3, 1)
  keep = jnp.array([True, False, True, False])
  s = buf.add(s, batch([1, 2, 3, 4], policy=1), keep)
  assert int(s.size) == 2
  np.testing.assert_array_equal(s.data.reward[:3], [1, 3, 0])
  np.testing.assert_array_equal(s.data.policy[:2], [1, 1])
  s = buf.add(s, batch([5, 6, 7, 8]), jnp.zeros(4, bool))  # nothing kept: unchanged
  assert int(s.size) == 2 and int(s.insert) == 2


def test_sampling_never_returns_unwritten_slots():
  s = buf.init(1000, 3, 1)
  s = buf.add(s, batch(np.arange(1, 8)), jnp.ones(7, bool))  # markers 1..7, rest zeros
  out = jax.jit(buf.sample, static_argnums=2)(s, jax.random.PRNGKey(0), 4096)
  r = np.asarray(out.reward)
  assert r.min() >= 1 and r.max() <= 7
  assert len(np.unique(r)) == 7  # and all written ones are reachable
  assert out.obs.dtype == jnp.float32


def test_low_precision_obs_and_memory_figure():
  s = buf.init(4, 60, 2, "bfloat16")
  assert s.data.obs.dtype == jnp.bfloat16
  out = buf.sample(buf.add(s, batch([1.5, 2.5], obs_size=60)), jax.random.PRNGKey(1), 2)
  assert out.obs.dtype == jnp.float32
  assert buf.bytes_per_transition(60, 2) == 499
  assert buf.bytes_per_transition(60, 2, "bfloat16") == 259


def test_bad_sizes_raise():
  with pytest.raises(ValueError):
    buf.init(0, 3, 1)
  with pytest.raises(ValueError):
    buf.add(buf.init(2, 3, 1), batch([1, 2, 3]))
