"""Random-policy rollouts and env-throughput benchmarks, on every CPU core.

The C-MuJoCo backend (`envs/cpu_physics.py`) uses every core from one process (its
thread pool); what follows is for the MJX backend. XLA:CPU runs one vmapped MJX program
on about one core (measured on this machine kind, 2026-12-13), and `shard_map` over forced
host devices does not use the cores either (docs/devices.md). What works is one
process per core: `run_on_cores` starts one worker per core with `ceil(num_envs / P)`
envs each. Worker 0 compiles first, using every core, and fills the persistent XLA
cache; the others then load the same executable from it instead of compiling again.
After a barrier each worker pins all its threads to its own core and runs the timed
part; the reported rate is the sum of the workers' env steps over the slowest
worker's wall time. `processes=1` runs in this process.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import tempfile
import time
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class RolloutResult:
  """What one rollout measured (all envs of one process)."""

  env: str
  num_envs: int
  steps: int  # env steps per env
  env_steps: int  # num_envs * steps
  compile_s: float  # jit of reset + the rollout chunk, first call included
  wall_s: float  # timed part (after compile)
  cpu_s: float  # process CPU time over the timed part
  episode_returns: np.ndarray  # [E] finished episodes
  episode_costs: np.ndarray  # [E]

  @property
  def steps_per_s(self) -> float:
    return self.env_steps / max(self.wall_s, 1e-9)


def random_rollout(name: str, *, num_envs: int, steps: int, seed: int = 0, chunk: int = 100,
                   barrier: Any = None, core: int | None = None,
                   **overrides) -> RolloutResult:
  """Uniform random actions on `num_envs` auto-resetting envs for `steps` steps each.

  The rollout runs as jitted scans of `chunk` steps; finished episodes' return and cost
  are read from the auto-reset wrapper (`info["final_return"]`, `info["final_cost"]`).
  """
  import jax  # pylint: disable=g-import-not-at-top
  import envs  # pylint: disable=g-import-not-at-top

  env = envs.wrappers.wrap_for_training(envs.make(name, **overrides))
  chunk = max(1, min(chunk, steps))
  n_chunks = -(-steps // chunk)

  @jax.jit
  def run_chunk(state, key):
    def body(s, k):
      a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
      s = env.step(s, a)
      return s, (s.done, s.info["final_return"], s.info["final_cost"])
    return jax.lax.scan(body, state, jax.random.split(key, chunk))

  key = jax.random.PRNGKey(seed)
  k_reset, key = jax.random.split(key)
  t0 = time.perf_counter()
  state = jax.jit(env.reset)(jax.random.split(k_reset, num_envs))
  state, _ = run_chunk(state, jax.random.PRNGKey(seed + 10_000))  # compile + warm up
  jax.block_until_ready(state.obs)
  compile_s = time.perf_counter() - t0
  if barrier is not None:
    barrier.wait()
  if core is not None:
    pin_threads(core)
  returns, costs = [], []
  t0, c0 = time.perf_counter(), time.process_time()
  for i in range(n_chunks):
    key, sub = jax.random.split(key)
    state, (done, ret, cost) = run_chunk(state, sub)
    done = np.asarray(done)
    returns.append(np.asarray(ret)[done])
    costs.append(np.asarray(cost)[done])
  jax.block_until_ready(state.obs)
  wall, cpu = time.perf_counter() - t0, time.process_time() - c0
  return RolloutResult(env=name, num_envs=num_envs, steps=n_chunks * chunk,
                       env_steps=num_envs * n_chunks * chunk, compile_s=compile_s,
                       wall_s=wall, cpu_s=cpu, episode_returns=np.concatenate(returns),
                       episode_costs=np.concatenate(costs))


def pin_threads(core: int) -> None:
  """Pins every thread of this process (XLA's pools included) to one core (Linux)."""
  try:
    for tid in os.listdir("/proc/self/task"):
      os.sched_setaffinity(int(tid), {core})
  except (AttributeError, OSError, FileNotFoundError):  # not Linux: stay unpinned
    pass


def _worker(rank: int, core: int, kwargs: dict, compiled, barrier, queue) -> None:
  try:
    if rank > 0:
      compiled.wait()  # worker 0 fills the compile cache first
    queue.put((rank, random_rollout(barrier=_Signal(compiled, barrier, rank), core=core,
                                    **kwargs), None))
  except Exception as e:  # pylint: disable=broad-except
    compiled.set()
    barrier.abort()
    queue.put((rank, None, f"{type(e).__name__}: {e}"))


class _Signal:
  """Barrier adapter: worker 0 announces its compile is done before it waits."""

  def __init__(self, compiled, barrier, rank: int):
    self.compiled, self.barrier, self.rank = compiled, barrier, rank

  def wait(self) -> None:
    if self.rank == 0:
      self.compiled.set()
    self.barrier.wait()


def available_cores() -> list[int]:
  try:
    return sorted(os.sched_getaffinity(0))
  except AttributeError:
    return list(range(os.cpu_count() or 1))


@dataclasses.dataclass(frozen=True)
class ParallelResult:
  """Per-process results and their sum."""

  results: list[RolloutResult]
  wall_s: float  # timed part, first start to last end

  @property
  def env_steps(self) -> int:
    return sum(r.env_steps for r in self.results)

  @property
  def steps_per_s(self) -> float:
    return self.env_steps / max(self.wall_s, 1e-9)

  @property
  def compile_s(self) -> float:
    return max(r.compile_s for r in self.results)

  @property
  def cores_used(self) -> float:
    return sum(r.cpu_s for r in self.results) / max(self.wall_s, 1e-9)

  @property
  def episode_returns(self) -> np.ndarray:
    return np.concatenate([r.episode_returns for r in self.results])

  @property
  def episode_costs(self) -> np.ndarray:
    return np.concatenate([r.episode_costs for r in self.results])


def run_on_cores(name: str, *, num_envs: int, steps: int, processes: int | None = None,
                 seed: int = 0, chunk: int = 100, **overrides) -> ParallelResult:
  """`random_rollout` split over `processes` pinned worker processes (default: all cores).

  Every worker gets `ceil(num_envs / P)` envs (equal shapes share one compiled program)
  and seed `seed + i`, so the envs are independent across workers. The C-MuJoCo backend
  (`backend="mujoco"`, the default on a CPU) steps every env on a thread pool over all
  cores already, so it defaults to one process.
  """
  cores = available_cores()
  if processes is None and overrides.get("scene", "mjx") == "original":
    processes = 1
  if processes is None:
    from envs import cpu_physics  # pylint: disable=g-import-not-at-top
    backend = overrides.get("backend") or cpu_physics.default_backend()
    processes = 1 if backend == "mujoco" else None
  p = len(cores) if processes is None else int(processes)
  if p < 1 or num_envs < p:
    raise ValueError(f"need 1 <= processes <= num_envs, got processes={p}, num_envs={num_envs}")
  if p == 1:
    r = random_rollout(name, num_envs=num_envs, steps=steps, seed=seed, chunk=chunk, **overrides)
    return ParallelResult([r], r.wall_s)
  per_worker = -(-num_envs // p)
  ctx = mp.get_context("spawn")
  barrier, queue, compiled = ctx.Barrier(p), ctx.Queue(), ctx.Event()
  saved = {k: os.environ.get(k) for k in ("JAX_COMPILATION_CACHE_DIR",
                                          "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")}
  tmp = None
  if not saved["JAX_COMPILATION_CACHE_DIR"]:  # the workers share a cache for this run
    tmp = tempfile.TemporaryDirectory(prefix="sgawp-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tmp.name
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
  try:
    procs = []
    for i in range(p):
      kwargs = dict(name=name, num_envs=per_worker, steps=steps, seed=seed + i, chunk=chunk,
                    **overrides)
      proc = ctx.Process(target=_worker,
                         args=(i, cores[i % len(cores)], kwargs, compiled, barrier, queue))
      proc.start()
      procs.append(proc)
    outs = [queue.get() for _ in range(p)]
    for proc in procs:
      proc.join()
  finally:
    for k, v in saved.items():
      if v is None:
        os.environ.pop(k, None)
      else:
        os.environ[k] = v
    if tmp is not None:
      tmp.cleanup()
  errors = [err for _, r, err in outs if err is not None]
  if errors:
    raise RuntimeError(f"rollout worker failed: {errors[0]}")
  results = [r for _, r, _ in sorted(outs, key=lambda o: o[0])]
  # Workers start together at the barrier; the slowest one bounds the wall time.
  return ParallelResult(results, max(r.wall_s for r in results))
