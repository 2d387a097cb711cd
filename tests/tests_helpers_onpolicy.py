"""`train(alg, seeds, iters)`: an on-policy algorithm's iterations jitted as one scan."""

import jax


def train(alg, seeds, iters):
  """The final carry and the stacked reports of `iters` iterations."""
  return jax.jit(lambda: jax.lax.scan(lambda c, _: alg.iteration(c), alg.init(seeds), None,
                                      length=iters))()
