"""Learner-only seed scaling: one SAC + one DDPG update per iteration (the SGAWP pair),
for 1 seed, S seeds vmapped, and S seeds unrolled in one jit; prints ms per iteration
and the cores busy (process CPU time over wall time).

  python experiments/seed_scaling.py --seeds 3 --iters 200

Batch and widths default to the trainer's CPU config (batch 128, 128x128, PointGoal2's
obs 60 / act 2). Run it with `XLA_FLAGS=...` to compare XLA:CPU options.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import tyro

from sgawp_jax.learners import buffer as buf
from sgawp_jax import learners
from sgawp_jax.learners.config import LearnerConfig


@dataclasses.dataclass(frozen=True)
class Args:
  seeds: int = 3
  iters: int = 200
  batch: int = 128
  hidden: tuple[int, ...] = (128, 128)
  obs: int = 60
  act: int = 2


def _programs(a: Args):
  spec = learners.Spec(a.obs, a.act)
  sac, ddpg = learners.get("sac"), learners.get("ddpg")
  cs = LearnerConfig(algo="sac", hidden=a.hidden, batch_size=a.batch)
  cd = LearnerConfig(algo="ddpg", hidden=a.hidden, batch_size=a.batch, conservative=True)
  data = buf.init(10_000, a.obs, a.act).replace(size=jnp.asarray(10_000, jnp.int32))

  def init(k):
    k1, k2 = jax.random.split(k)
    return {"task": sac.init(k1, spec, cs), "safety": ddpg.init(k2, spec, cd)}

  def update(st, k):
    k1, k2, k3, k4 = jax.random.split(k, 4)
    return {"task": sac.update(st["task"], buf.sample(data, k1, a.batch), k2)[0],
            "safety": ddpg.update(st["safety"], buf.sample(data, k3, a.batch), k4)[0]}

  def vmapped(s):
    @jax.jit
    def run(st, key):
      body = lambda c, k: (jax.vmap(update)(c, jax.random.split(k, s)), None)
      return jax.lax.scan(body, st, jax.random.split(key, a.iters))[0]
    return run, jax.vmap(init)(jax.random.split(jax.random.PRNGKey(0), s))

  def unrolled(s):
    @jax.jit
    def run(st, key):
      def body(c, k):
        ks = jax.random.split(k, s)
        return [update(c[i], ks[i]) for i in range(s)], None
      return jax.lax.scan(body, st, jax.random.split(key, a.iters))[0]
    return run, [init(k) for k in jax.random.split(jax.random.PRNGKey(0), s)]

  return {"1 seed": vmapped(1), f"{a.seeds} seeds vmapped": vmapped(a.seeds),
          f"{a.seeds} seeds unrolled": unrolled(a.seeds)}


def main(a: Args) -> None:
  base = None
  for name, (run, state) in _programs(a).items():
    state = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))  # compile + warm-up
    c0, t0 = os.times(), time.time()
    jax.block_until_ready(run(state, jax.random.PRNGKey(2)))
    dt, c1 = time.time() - t0, os.times()
    cores = (c1.user - c0.user + c1.system - c0.system) / dt
    ms = 1000 * dt / a.iters
    base = base or ms
    print(f"{name:>20}: {ms:6.2f} ms/iteration ({ms / base:.2f}x one seed), "
          f"{cores:.2f} cores busy")


if __name__ == "__main__":
  main(tyro.cli(Args))
