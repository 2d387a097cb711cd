"""Work on the marked rows of a batch only, a fixed-size chunk at a time.

A batched step in which only some envs need costly work (the full scene for envs near an
object, a fresh layout for envs whose episode ended) would pay for every env under
`vmap` + `where`. `update_rows` gathers the marked rows to the front, runs the work on
chunks of `chunk` rows inside a `lax.while_loop` that stops after the last marked row,
and scatters the results back, so the cost follows the number of marked rows while the
program keeps static shapes.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp


def chunk_size(n: int, chunks: int) -> int:
  """Rows per chunk when `n` rows are split into at most `chunks` chunks."""
  return max(1, -(-n // chunks))


def update_rows(mark: jax.Array, fn: Callable[[Any], Any], inputs: Any, out: Any,
                chunk: int) -> Any:
  """`out` with each marked row `i` replaced by row `i` of `fn(inputs)`.

  Args:
    mark: `[N]` bool, the rows to compute.
    fn: maps a `[chunk]`-row pytree gathered from `inputs` to a `[chunk]`-row pytree of
      `out`'s structure (it sees valid rows and clipped copies of the last row as
      padding; the padding's results are dropped).
    inputs: pytree of `[N, ...]` arrays.
    out: pytree of `[N, ...]` arrays: the rows kept where `mark` is False.
    chunk: rows per call of `fn` (static).
  Returns:
    `out`'s structure, `[N, ...]`; rows are independent of which other rows are marked.
  """
  n = mark.shape[0]
  order = jnp.argsort(~mark, stable=True)  # marked rows first, in index order
  count = jnp.sum(mark)
  order = jnp.concatenate([order, jnp.full(((-n) % chunk,), n, order.dtype)])
  order = jnp.where(jnp.arange(order.shape[0]) < count, order, n)  # past the end: dropped

  def body(carry):
    i, out = carry
    idx = jax.lax.dynamic_slice_in_dim(order, i * chunk, chunk)
    sub = fn(jax.tree.map(lambda x: jnp.take(x, idx, axis=0, mode="clip"), inputs))
    return i + 1, jax.tree.map(lambda o, s: o.at[idx].set(s, mode="drop"), out, sub)

  _, out = jax.lax.while_loop(lambda c: c[0] * chunk < count, body, (jnp.array(0), out))
  return out
