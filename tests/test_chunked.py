"""envs.chunked.update_rows: only the marked rows are computed, the rest are kept."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import chunked


def test_chunk_size():
  assert [chunked.chunk_size(n, 8) for n in (1, 7, 8, 9, 16, 17)] == [1, 1, 1, 2, 2, 3]


class UpdateRowsTest(chex.TestCase):

  @chex.variants(with_jit=True, without_jit=True)
  def test_marked_rows_get_fn_the_rest_keep_out(self):
    x = {"a": jnp.arange(7.0), "b": jnp.arange(14.0).reshape(7, 2)}
    out = {"a": -jnp.ones(7), "b": -jnp.ones((7, 2))}
    calls = []

    def fn(sub):
      calls.append(sub["a"].shape)  # traced once per chunk shape
      return {"a": 10 * sub["a"], "b": sub["b"] + 100}

    mark = jnp.array([False, True, False, True, True, False, True])
    got = self.variant(lambda m, i, o: chunked.update_rows(m, fn, i, o, chunk=3))(mark, x, out)
    np.testing.assert_array_equal(got["a"], [-1, 10, -1, 30, 40, -1, 60])
    np.testing.assert_array_equal(got["b"][:, 0], [-1, 102, -1, 106, 108, -1, 112])
    np.testing.assert_array_equal(got["b"][:, 1], [-1, 103, -1, 107, 109, -1, 113])
    assert set(calls) == {(3,)}

  @chex.variants(with_jit=True, without_jit=True)
  def test_no_marked_row_calls_nothing_and_all_marked_computes_all(self):
    x, out = jnp.arange(5.0), jnp.zeros(5)
    count = lambda m: self.variant(
        lambda m: chunked.update_rows(m, lambda s: s + 1, x, out, chunk=2))(m)
    np.testing.assert_array_equal(count(jnp.zeros(5, bool)), np.zeros(5))
    np.testing.assert_array_equal(count(jnp.ones(5, bool)), np.arange(5.0) + 1)


@pytest.mark.parametrize("chunk", [1, 2, 4, 8])
def test_result_does_not_depend_on_the_chunk(chunk):
  key = jax.random.PRNGKey(0)
  mark = jax.random.bernoulli(key, 0.4, (8,))
  x = jax.random.normal(jax.random.PRNGKey(1), (8, 3))
  got = jax.jit(lambda m, x: chunked.update_rows(m, jnp.sin, x, jnp.zeros_like(x), chunk))(mark, x)
  want = np.where(np.asarray(mark)[:, None], np.sin(np.asarray(x)), 0.0)
  np.testing.assert_allclose(got, want, rtol=1e-6)
