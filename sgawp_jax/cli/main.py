"""The `sgawp` command: `sgawp <command> [options]`; `sgawp <command> --help` for each.

Commands:
  train          train SGAWP or a baseline (--algo) on one env, seeds vmapped
  eval           reload a run's checkpoint and evaluate its policies
  rollout        vectorised random-policy rollout: env-steps/s, episode reward and cost
  bench env      env throughput: env-steps/s, compile time, cores used
  bench train    end-to-end training throughput (after warm-up training), 1 and 3 seeds
  sweep          run a grid of envs x algorithms x seeds from a TOML file (experiments/)
  table          the paper's tables (reward, cost: mean ± std over seeds) of a sweep
  plot           learning curves (Figs. 5, 6) and box plots (Figs. 7, 8) of a sweep
  render         video of one episode of a trained run's policy (mp4 or gif)

Options: --version prints the version. Bad input is one line on stderr (exit 2); a
diverged run, or a file that cannot be written, one line (exit 1); an error inside the
program prints its traceback (exit 1).
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from typing import Sequence

import numpy as np


def _enable_compile_cache() -> None:
  """Persistent XLA cache: a second run of the same program skips compilation."""
  path = os.environ.get("SGAWP_COMPILE_CACHE", os.path.expanduser("~/.cache/sgawp-jax/xla"))
  if path.lower() in ("", "0", "off", "none"):
    return
  # Environment variables, so that worker processes (envs.bench) use the cache too.
  os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", path)
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")


def _env_name(name: str) -> str:
  import envs  # pylint: disable=g-import-not-at-top
  return envs.resolve(name).name  # ValueError listing the valid names


def _summary(values: np.ndarray) -> str:
  if values.size == 0:
    return "n/a (no episode finished: raise --steps to >= the episode length, 1000)"
  return f"{values.mean():.3f} ± {values.std():.3f} over {values.size} episodes"


def rollout_main(argv: Sequence[str]) -> None:
  p = argparse.ArgumentParser(prog="sgawp rollout", description=(
      "Vectorised random-policy rollout (uniform actions in [-1, 1]) on every core. "
      "Prints env-steps/s and the episode reward and cost of finished episodes."))
  p.add_argument("--env", default="PointGoal2", help="env name or Safety-Gymnasium id")
  p.add_argument("--num-envs", type=int, default=512, help="total envs over all processes")
  p.add_argument("--steps", type=int, default=1000, help="env steps per env")
  p.add_argument("--processes", type=int, default=None,
                 help="worker processes, one pinned per core (default: every core)")
  p.add_argument("--seed", type=int, default=0)
  a = p.parse_args(argv)
  from envs import bench  # pylint: disable=g-import-not-at-top
  name = _env_name(a.env)
  res = bench.run_on_cores(name, num_envs=a.num_envs, steps=a.steps, processes=a.processes,
                           seed=a.seed)
  print(f"{name}: {res.env_steps} env steps by {len(res.results)} process(es) in "
        f"{res.wall_s:.1f} s -> {res.steps_per_s:,.0f} env-steps/s "
        f"(compile {res.compile_s:.1f} s, {res.cores_used:.2f} cores busy)")
  print(f"episode reward: {_summary(res.episode_returns)}")
  print(f"episode cost:   {_summary(res.episode_costs)}")


def bench_env_main(argv: Sequence[str]) -> None:
  p = argparse.ArgumentParser(prog="sgawp bench env", description=(
      "Env throughput of random-action rollouts: env-steps/s, compile time, cores used."))
  p.add_argument("--env", default=["PointGoal2"], nargs="+",
                 help="env names; 'all' for every registered env")
  p.add_argument("--num-envs", type=int, nargs="+", default=[1024],
                 help="total envs (several values: a scaling sweep)")
  p.add_argument("--steps", type=int, default=200, help="timed env steps per env")
  p.add_argument("--processes", type=int, default=None,
                 help="worker processes, one pinned per core (default: every core for "
                      "mjx, one for mujoco, whose thread pool uses every core)")
  p.add_argument("--backend", choices=("mjx", "mujoco"), nargs="+", default=[None],
                 help="physics backend(s) (default: SGAWP_PHYSICS, else mujoco on a CPU)")
  p.add_argument("--scene", choices=("mjx", "original"), default=None,
                 help="'mjx': the project's scene; 'original': Safety-Gym's own (mujoco "
                      "backend only); default: the env's (envs.registry.default_scene: "
                      "mjx)")
  p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                 help="a TaskConfig field of every env benched (repeatable), e.g. "
                      "vase_joint=free")
  a = p.parse_args(argv)
  import envs  # pylint: disable=g-import-not-at-top
  from envs import bench, cpu_physics  # pylint: disable=g-import-not-at-top
  try:
    overrides = envs.registry.parse_overrides(a.set)
    envs.registry.with_overrides(envs.resolve("PointGoal1"), **overrides)  # the fields exist
  except ValueError as e:
    p.error(f"--set: {e}")
  names = envs.names() if a.env == ["all"] else [_env_name(n) for n in a.env]
  print(f"{'env':14s} {'backend':>7s} {'scene':>8s} {'num_envs':>8s} {'procs':>5s} "
        f"{'env-steps/s':>12s} {'compile_s':>9s} {'cores':>5s}")
  for name in names:
    for backend in a.backend:
      backend = backend or cpu_physics.default_backend()
      scene = a.scene or envs.registry.default_scene(envs.resolve(name), backend)
      for n in a.num_envs:
        res = bench.run_on_cores(name, num_envs=n, steps=a.steps, processes=a.processes,
                                 backend=backend, scene=scene, **overrides)
        print(f"{name:14s} {backend:>7s} {scene:>8s} {n:8d} {len(res.results):5d} "
              f"{res.steps_per_s:12,.0f} {res.compile_s:9.1f} {res.cores_used:5.2f}",
              flush=True)


def _train(argv: Sequence[str]) -> None:
  from sgawp_jax.cli.train import train_main  # pylint: disable=g-import-not-at-top
  train_main(argv)


def _eval(argv: Sequence[str]) -> None:
  from sgawp_jax.cli.train import eval_main  # pylint: disable=g-import-not-at-top
  eval_main(argv)


def _bench_train(argv: Sequence[str]) -> None:
  from sgawp_jax.cli.train import bench_train_main  # pylint: disable=g-import-not-at-top
  bench_train_main(argv)


def _sweep(argv: Sequence[str]) -> None:
  from sgawp_jax.sweeps.runner import main as sweep_main  # pylint: disable=g-import-not-at-top
  sweep_main(argv)


def _table(argv: Sequence[str]) -> None:
  from sgawp_jax.analysis.tables import main as table_main  # pylint: disable=g-import-not-at-top
  table_main(argv)


def _plot(argv: Sequence[str]) -> None:
  from sgawp_jax.analysis.plots import main as plot_main  # pylint: disable=g-import-not-at-top
  plot_main(argv)


def _render(argv: Sequence[str]) -> None:
  from sgawp_jax.analysis.render import main as render_main  # pylint: disable=g-import-not-at-top
  render_main(argv)


COMMANDS = {"train": _train, "eval": _eval, "rollout": rollout_main, "sweep": _sweep,
            "table": _table, "plot": _plot, "render": _render}
BENCH = {"env": bench_env_main, "train": _bench_train}


def is_input_error(e: BaseException) -> bool:
  """True for a ValueError one of the project's own checks raised on purpose (`raise
  ValueError(...)` in envs/ or sgawp_jax/), False for one from deeper inside (a library,
  or a bug such as a failed unpacking), which deserves its traceback."""
  tb = traceback.extract_tb(e.__traceback__)
  if not tb:
    return False
  last = tb[-1]
  root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  here = os.path.abspath(last.filename)
  ours = any(here.startswith(os.path.join(root, d) + os.sep) for d in ("envs", "sgawp_jax"))
  return ours and (last.line or "").lstrip().startswith("raise ")


def main(argv: Sequence[str] | None = None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  if not argv or argv[0] in ("-h", "--help"):
    print(__doc__)
    return 0
  if argv[0] in ("-V", "--version"):
    from importlib.metadata import version  # pylint: disable=g-import-not-at-top
    print(f"sgawp {version('sgawp-jax')}")
    return 0
  cmd, rest = argv[0], argv[1:]
  if cmd == "bench":
    if not rest or rest[0] in ("-h", "--help") or rest[0] not in BENCH:
      print(__doc__)
      return 0 if rest and rest[0] in ("-h", "--help") else 2
    fn, rest = BENCH[rest[0]], rest[1:]
  elif cmd in COMMANDS:
    fn = COMMANDS[cmd]
  else:
    print(f"sgawp: unknown command {cmd!r}\n{__doc__}", file=sys.stderr)
    return 2
  _enable_compile_cache()
  try:
    fn(rest)
  except ValueError as e:
    if not is_input_error(e):
      raise
    print(f"sgawp {cmd}: error: {e}", file=sys.stderr)
    return 2
  except FloatingPointError as e:  # a diverged run (training.loop.TrainingDiverged)
    print(f"sgawp {cmd}: {e}", file=sys.stderr)
    return 1
  except OSError as e:  # a file that cannot be written or read: full disk, read-only, ...
    where = f" {e.filename}:" if getattr(e, "filename", None) else ""
    print(f"sgawp {cmd}: error:{where} {e.strerror or e}", file=sys.stderr)
    if type(e).__name__ == "CheckpointWriteError":  # its writer threads would print on
      sys.stdout.flush()
      sys.stderr.flush()
      os._exit(1)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
