"""The first compiled program of a training run (`init`) must finish on XLA:CPU.

PPO/TRPO with 3 seeds on the C-MuJoCo backend hung forever at 0 % CPU in `init_c()`
(main thread in `CpuPjRtRawLoadedExecutable::Execute` -> `tsl::BlockUntilReady`). The
cause was not the physics callback (no thread was in it, the MuJoCo rollout pool was
idle, and the MJX backend hung the same way): both `tf_XLAEigen` intra-op threads (2 on
a 2-core machine) sat in `lapack_sgeqrf_ffi` / `lapack_sorgqr_ffi` ->
`jax::ParallelBatchMap` -> `BlockingCounter::Wait`. On jaxlib 0.10.2, a batched LAPACK
kernel (here the QR of `nn.initializers.orthogonal`, batched by the seed vmap) splits
its batch into chunks on the very intra-op pool it runs on and blocks until they are
done; when every pool thread is inside such a kernel, nobody runs the chunks. Whether it
happens depends on timing (two independent QRs started together), so it came and went
with the load. The on-policy nets now initialise without LAPACK (agents/onpolicy.py).

The tests: no `init` program of an algorithm lowers to a LAPACK call (deterministic, the
real guard), and PPO's `init` on the C backend with 3 seeds finishes in a subprocess
with a timeout (under `-m slow`), so a regression fails instead of hanging the suite.
"""

import dataclasses
import os
import subprocess
import sys
import textwrap

import jax
import pytest

from sgawp_jax.training import registry as algos
from sgawp_jax.training import loop

_ALGOS = ("ppo", "ppo-lag", "trpo", "trpo-lag", "sgawp", "sac-lag")


def _init_text(algo: str, seeds: int = 3) -> str:
  spec = algos.get(algo)
  cfg = spec.default()
  if hasattr(cfg, "num_envs"):
    cfg = dataclasses.replace(cfg, num_envs=16)
  env = loop.make_env("fake:PointMass")
  alg = spec.build(env, cfg, episode_length=None, eval_episodes=2)
  return jax.jit(lambda: alg.init(list(range(seeds)))).lower().as_text()


@pytest.mark.parametrize("algo", _ALGOS)
def test_init_has_no_lapack_call(algo):
  """A batched LAPACK call in a jitted program can deadlock XLA:CPU's intra-op pool
  (jaxlib 0.10.2 `ParallelBatchMap`), so the seed-vmapped `init` must have none."""
  try:
    text = _init_text(algo)
  except ValueError as e:  # a config this fake env cannot take: not what is tested
    pytest.skip(str(e))
  calls = sorted({l.split("@")[1].split("(")[0] for l in text.splitlines()
                  if "custom_call @lapack" in l})
  assert not calls, f"{algo} init calls LAPACK: {calls}"


_INIT_SCRIPT = textwrap.dedent("""
    import dataclasses, faulthandler, os, sys
    os.sched_setaffinity(0, [int(c) for c in sys.argv[2].split(",")])  # before jax starts
    faulthandler.dump_traceback_later(float(sys.argv[1]), exit=True)
    import jax
    from sgawp_jax.training import registry as algos
    from sgawp_jax.training import loop
    from sgawp_jax.training.config import RunConfig
    run = RunConfig(env="PointGoal2", seeds=3, total_steps=16000, log_every=16000,
                    eval_every=16000, checkpoint_every=16000, eval_episodes=2)
    spec = algos.get("ppo")
    env = loop.make_env(run.env)
    assert env.backend == "mujoco", env.backend
    alg = spec.build(env, dataclasses.replace(spec.default(), num_envs=16),
                     episode_length=None, eval_episodes=2)
    trainer = loop.Trainer(alg, run)
    init_c, _ = trainer.compiled("init")
    jax.block_until_ready(init_c())
    print("INIT DONE", flush=True)
""")


@pytest.mark.slow  # a timing-dependent repro; test_init_has_no_lapack_call guards the cause
def test_ppo_init_three_seeds_on_c_backend_finishes():
  """The reported repro's first program (PPO, PointGoal2, 3 seeds x 16 envs, C backend),
  on at most 2 cores (where XLA:CPU's pool is smallest), with a timeout."""
  env = dict(os.environ, SGAWP_PHYSICS="mujoco", JAX_PLATFORMS="cpu",
             SGAWP_COMPILE_CACHE="off")
  env.pop("JAX_COMPILATION_CACHE_DIR", None)
  cpus = sorted(os.sched_getaffinity(0))[:2]
  proc = subprocess.run(
      [sys.executable, "-c", _INIT_SCRIPT, "150", ",".join(map(str, cpus))], env=env,
      capture_output=True, text=True, timeout=240,
      cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  assert "INIT DONE" in proc.stdout, (
      f"init did not finish (rc {proc.returncode}):\n{proc.stdout}\n{proc.stderr[-4000:]}")
