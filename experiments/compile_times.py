"""Cold compile time of the batched env's `reset` and `step` (no persistent cache).

    python experiments/compile_times.py [ENV ...] [--num-envs 1024]

Prints one row per env: seconds to lower and compile `jit(reset)` and `jit(step)` of
`envs.wrappers.wrap_for_training(env)` (auto-reset included in the step), measured with
`jax.jit(f).lower(...).compile()` in a fresh process with the XLA cache off.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)

import jax  # pylint: disable=g-import-not-at-top
import jax.numpy as jnp  # pylint: disable=g-import-not-at-top

import envs  # pylint: disable=g-import-not-at-top


def compile_seconds(name: str, num_envs: int) -> tuple[float, float]:
  env = envs.wrappers.wrap_for_training(envs.make(name))
  keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
  t0 = time.perf_counter()
  reset = jax.jit(env.reset).lower(keys).compile()
  t_reset = time.perf_counter() - t0
  state = reset(keys)
  action = jnp.zeros((num_envs, env.action_size))
  t0 = time.perf_counter()
  jax.jit(env.step).lower(state, action).compile()
  return t_reset, time.perf_counter() - t0


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("env", nargs="*", default=["PointGoal2"])
  p.add_argument("--num-envs", type=int, default=1024)
  a = p.parse_args()
  print(f"{'env':14s} {'reset_s':>8s} {'step_s':>8s} {'total_s':>8s}")
  for name in (envs.names() if a.env == ["all"] else a.env):
    r, s = compile_seconds(name, a.num_envs)
    print(f"{name:14s} {r:8.1f} {s:8.1f} {r + s:8.1f}", flush=True)


if __name__ == "__main__":
  main()
