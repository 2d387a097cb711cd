"""Three-point threshold (Algorithm 3) and the episode-minimum tracker / safety filter."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sgawp_jax
from sgawp_jax.sgawp import threshold as thr


def formula(x):
  x = np.sort(np.asarray(x, np.float64))  # Algorithm 3 sorts, then takes ends and mean
  return (x[0] + 4 * x.mean() + x[-1]) / 6


class ThreePointTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_random_arrays_match_formula(self):
    f = self.variant(sgawp_jax.three_point_threshold)
    rng = np.random.default_rng(0)
    for k in (1, 2, 3, 7, 64):
      x = rng.normal(size=k).astype(np.float32) * 3 - 1
      np.testing.assert_allclose(f(jnp.asarray(x)), formula(x), rtol=1e-5, atol=1e-6)

  @chex.variants(with_jit=True, without_jit=True)
  def test_edge_cases(self):
    f = self.variant(sgawp_jax.three_point_threshold)
    np.testing.assert_allclose(f(jnp.array([2.5])), 2.5)  # one episode: the value itself
    np.testing.assert_allclose(f(jnp.full((5,), -0.3)), -0.3, rtol=1e-6)  # all equal
    np.testing.assert_allclose(f(jnp.array([-10.0, 0.0, 0.0, 0.0])), (-10 - 10 + 0) / 6,
                               rtol=1e-6)  # an outlier pulls by (1 + 4/K)/6
    assert bool(jnp.isneginf(f(jnp.array([-jnp.inf, 1.0]))))

  def test_bad_shapes_raise(self):
    with pytest.raises(ValueError):
      sgawp_jax.three_point_threshold(jnp.zeros((0,)))
    with pytest.raises(ValueError):
      sgawp_jax.three_point_threshold(jnp.zeros((2, 3)))


def test_tracker_updates_every_k_episodes_and_starts_open():
  k, n = 3, 2
  st = thr.init(n, k)
  assert bool(jnp.isneginf(st.value))  # first K episodes: every safety transition is kept
  assert bool(thr.keep_mask(st, jnp.array([-1e9, 0.0])).all())
  obs = jax.jit(thr.observe)
  # env 0 episode: rewards 0.5, -0.2 (min -0.2), ends; env 1 keeps going.
  st = obs(st, jnp.array([0.5, 1.0]), jnp.array([False, False]))
  st = obs(st, jnp.array([-0.2, 0.3]), jnp.array([True, False]))
  assert int(st.count) == 1 and bool(jnp.isneginf(st.value))
  # env 0 new episode min 0.7 ends, env 1 ends with min 0.3: 3 minima -> update.
  st = obs(st, jnp.array([0.7, 2.0]), jnp.array([True, True]))
  np.testing.assert_allclose(st.value, formula([-0.2, 0.7, 0.3]), rtol=1e-6)
  assert int(st.count) == 0 and int(st.updates) == 1
  np.testing.assert_array_equal(st.episode_min, [np.inf, np.inf])  # reset after done
  # The filter: r_t >= threshold.
  np.testing.assert_array_equal(
      thr.keep_mask(st, jnp.array([st.value - 1e-3, st.value])), [False, True])


def test_tracker_drops_episodes_beyond_k_in_one_step():
  st = thr.init(4, 2)
  st = thr.observe(st, jnp.array([1.0, 2.0, 3.0, -50.0]), jnp.ones(4, bool))
  np.testing.assert_allclose(st.value, formula([1.0, 2.0]), rtol=1e-6)
