"""`sgawp train`, `sgawp eval` and `sgawp bench train`: the command-line entries.

    sgawp train --algo ppo-lag --env PointGoal2 --seeds 3 --total-steps 1000000 --out runs/x
    sgawp train --algo sgawp --combo DDPG-SPDDPG --task.hidden 256 256 --resume --out runs/x
    sgawp eval --run runs/x --episodes 50
    sgawp bench train --algo sgawp --env PointGoal2 --seeds 1 3

The options come from the frozen config dataclasses themselves (tyro): the run's
(`RunConfig`: --env, --seeds, --total-steps, ...), the chosen algorithm's (its config
class, e.g. --num-envs, --task.hidden, --clip-ratio), and the output's below. `--algo`
is read first because it decides which config class the rest are parsed into.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Sequence

import tyro

from sgawp_jax.cli import helptext as ht
from sgawp_jax.training import registry
from sgawp_jax.training.config import RunConfig, check_numbers
from sgawp_jax.training.evaluation import evaluate_run, final_line

AlgoName = Literal[tuple(registry.names())]  # type: ignore[valid-type]


def _pre(argv: Sequence[str], *flags: str) -> dict[str, str | None]:
  """Values of `flags` in argv (the last one wins), without consuming anything."""
  p = argparse.ArgumentParser(add_help=False)
  for f in flags:
    p.add_argument(f)
  known, _ = p.parse_known_args(list(argv))
  return vars(known)


@dataclass(frozen=True)
class Output:
  """Where the run goes and how it starts (none of it changes the results)."""

  out: str | None = None
  """Run directory (default runs/<algo>): config.json, metrics.csv, tb/, checkpoints/."""
  resume: bool = False
  """Continue from the last checkpoint in --out (the config must match but for
  --total-steps)."""
  resume_step: int | None = None
  """With --resume: the checkpoint step to continue from (default: the newest readable
  one); later checkpoints are kept aside as <step>.replaced."""
  overwrite: bool = False
  """Replace the run in --out (only a run directory is ever cleared)."""
  tensorboard: bool = True
  """TensorBoard event files in <out>/tb/seed_<k>/."""
  progress: bool = True
  """Progress bar: env-steps/s, the last evaluation's ER/ESC, the last training episodes."""
  combo: str | None = None
  """sgawp: the paper's pair of learners, e.g. DDPG-SPDDPG (task-SP safety)."""
  preset: str | None = None
  """sgawp: a named whole config."""
  devices: int | None = None
  """Shard over the first N devices (default: all; one device runs the unsharded
  program). Not part of the run: a resume may use another count (docs/devices.md)."""
  coordinator: str | None = None
  """host:port of process 0, to span several processes (or JAX_COORDINATOR_ADDRESS)."""
  num_processes: int | None = None
  """Processes in all, with --coordinator (or JAX_NUM_PROCESSES)."""
  process_id: int | None = None
  """This process's index, with --coordinator (or JAX_PROCESS_ID)."""


def _command_type(spec: registry.AlgoSpec) -> type:
  """`TrainCommand` for one algorithm: output options, the run config and its config."""
  return dataclasses.make_dataclass("TrainCommand", [
      ("algo", AlgoName, dataclasses.field(default="sgawp")),
      ("output", Annotated[Output, tyro.conf.arg(name="")],
       dataclasses.field(default_factory=Output)),
      ("run", Annotated[RunConfig, tyro.conf.arg(name="")],
       dataclasses.field(default_factory=RunConfig)),
      ("config", Annotated[spec.config_type, tyro.conf.arg(name="")],
       dataclasses.field(default_factory=spec.default)),
  ], frozen=True)


_DOC = "Train one algorithm on one env, S seeds vmapped in one program."
_EXAMPLES = """examples:
  sgawp train --preset guided-lagrangian --env PointGoal1 --total-steps 1000000
  sgawp train --combo DDPG-SPDDPG --env PointGoal2 --seeds 3 --out runs/ddpg-spddpg
  sgawp train --algo ppo-lag --env PointGoal1 --lagrange.cost-limit 25 --seeds 3
  sgawp train --out runs/x --resume --total-steps 2000000"""
_ADVANCED = ("devices", "coordinator", "num_processes", "process_id", "tensorboard", "progress")


def help_text(name: str, config: Any) -> str:
  """`sgawp train --help` for `--algo name` with `config` as the defaults shown."""
  from sgawp_jax.sgawp.presets import COMBOS, PRESETS  # pylint: disable=g-import-not-at-top
  o, run = Output(), RunConfig()
  top = [ht._line("--algo {" + ",".join(registry.names()) + "}", f"({name}) the algorithm")]
  if name == "sgawp":
    top += [ht._line("--preset {" + ",".join(PRESETS) + "}",
                     "a named whole config: paper = Algorithms 1-3, guided-lagrangian = the "
                     "improved method"),
            ht._line("--combo {" + ",".join(COMBOS) + "}", "the paper's pair of learners "
                     "(task-SP safety)")]
  run_lines, _ = ht.option_lines(run)
  out_lines, _ = ht.option_lines(o, skip=("combo", "preset") + _ADVANCED)
  adv_lines, _ = ht.option_lines(o, skip=tuple(f.name for f in dataclasses.fields(o)
                                              if f.name not in _ADVANCED))
  lines = [f"usage: sgawp train [--algo NAME] [--env ENV] [OPTIONS]", "", _DOC,
           "Defaults shown in () are those of the chosen --algo/--preset/--combo; "
           "`sgawp train --algo NAME --help` shows another algorithm's options.", ""]
  lines += ht.group("run", top + run_lines + out_lines)
  own, nested = ht.option_lines(config)
  lines += ht.group(f"{name} options", own)
  by_type: dict[type, list[tuple[str, Any]]] = {}
  for path, v in nested:
    by_type.setdefault(type(v), []).append((path, v))
  for cls, items in by_type.items():
    if len(items) > 1:
      lines += ht.shared_group(f"{' / '.join(p for p, _ in items)} ({cls.__name__})", items)
    else:
      path, v = items[0]
      sub, deeper = ht.option_lines(v, prefix=path + ".")
      lines += ht.group(f"{path} ({cls.__name__})", sub)
  lines += ht.group("devices, processes and output", adv_lines)
  lines += [_EXAMPLES]
  return "\n".join(lines)


def parse_train(argv: Sequence[str]) -> Any:
  """The parsed `TrainCommand` with `--combo` / `--preset` applied; ValueError on a bad
  name or value."""
  pre = _pre(argv, "--algo", "--combo", "--preset")
  name = pre["algo"] or "sgawp"
  spec = registry.get(name)  # ValueError naming the choices
  default = registry.resolve(name, combo=pre["combo"], preset=pre["preset"])
  if "-h" in argv or "--help" in argv:
    print(help_text(name, default))
    raise SystemExit(0)
  cmd_t = _command_type(spec)
  cmd = tyro.cli(cmd_t, args=list(argv), prog="sgawp train", description=_DOC,
                 default=cmd_t(algo=name, config=default))
  cfg, o = cmd.config, cmd.output
  check_numbers(cfg)
  cfg.validate()
  return dataclasses.replace(cmd, config=cfg,
                             output=dataclasses.replace(o, out=o.out or f"runs/{name}"))


def train_main(argv: Sequence[str]) -> None:
  """`sgawp train ...`: trains, then prints the final evaluation."""
  from sgawp_jax.training import devices  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import distributed  # pylint: disable=g-import-not-at-top
  cmd = parse_train(argv)
  o = cmd.output
  # Before anything touches a device: joining other processes fixes the device list.
  if distributed.initialize(o.coordinator, o.num_processes, o.process_id):
    distributed.train_command(cmd)
    return
  from sgawp_jax.training.loop import train  # pylint: disable=g-import-not-at-top
  rows = train(cmd.run, cmd.algo, cmd.config, out=o.out, resume=o.resume,
               resume_step=o.resume_step, overwrite=o.overwrite,
               tensorboard=o.tensorboard, progress=o.progress,
               devices=devices.count(o.devices))
  last = [r for r in rows if r["step"] == rows[-1]["step"]] if rows else []
  if last:
    print(final_line(last, cmd.run.eval_episodes, name=json.load(
        open(os.path.join(o.out, "config.json")))["name"], env=cmd.run.env) +
        f"; wrote {o.out}")


# ---- eval ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class EvalArgs:
  """Reload a run's checkpoint and evaluate its policies (deterministic, fresh layouts)."""

  run: str
  """Run directory written by `sgawp train`."""
  episodes: int = 50
  """Evaluation episodes per seed."""
  step: int | None = None
  """Checkpoint step (default: the last one)."""


def eval_main(argv: Sequence[str]) -> None:
  """`sgawp eval --run DIR [--episodes 50] [--step N]`."""
  a = tyro.cli(EvalArgs, args=list(argv), prog="sgawp eval")
  res = evaluate_run(a.run, a.episodes, a.step)
  m = res["mean"]
  print(f"{res['name']} on {res['env']}, checkpoint step {res['step']}, {a.episodes} "
        f"episodes x {len(res['per_seed'])} seed(s):")
  for prefix, label in (("eval", "evaluated policy"), ("task_eval", "task policy")):
    if f"{prefix}_reward" in m:
      print(f"  {label}: ER {m[prefix + '_reward']:.2f}, ESC {m[prefix + '_cost']:.1f}, "
            f"cost rate {m[prefix + '_cost_rate']:.4f}")
  print(f"wrote {os.path.join(a.run, 'eval_%d.json' % res['step'])}")


# ---- bench train ----------------------------------------------------------------------------

@dataclass(frozen=True)
class BenchArgs:
  """End-to-end training throughput in the regime training is in: the policies are first
  trained for `warm_steps` (so they move and meet objects), then `chunks` chunks are timed."""

  algo: AlgoName = "sgawp"  # type: ignore[valid-type]
  """Algorithm to time, with its default config."""
  env: str = "PointGoal2"
  seeds: tuple[int, ...] = (1, 3)
  """Seed counts to measure (vmapped in one program)."""
  warm_steps: int = 48_000
  """Env steps per seed trained before timing (the warm-up and learning start included)."""
  chunks: int = 2
  """Timed chunks of `log_every` env steps each."""
  log_every: int = 16_000


def bench_train_main(argv: Sequence[str]) -> None:
  """`sgawp bench train`: env-steps/s per seed count, after `warm_steps` of training."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.loop import Trainer, make_env  # pylint: disable=g-import-not-at-top
  a = tyro.cli(BenchArgs, args=list(argv), prog="sgawp bench train")
  spec = registry.get(a.algo)
  env = make_env(a.env)
  print(f"{a.algo} on {a.env}: obs {env.observation_size}, act {env.action_size}; "
        f"{jax.devices()[0].device_kind}, {jax.device_count()} device(s)", flush=True)
  base = None
  for s in a.seeds:
    run = RunConfig(env=a.env, seeds=s, log_every=a.log_every, eval_every=a.log_every,
                    checkpoint_every=a.log_every, total_steps=a.warm_steps)
    cfg = spec.default()
    tr = Trainer(spec.build(env, cfg, episode_length=None, eval_episodes=1), run)
    t = time.time()
    init, c_i = tr.compiled("init")
    state = init()
    warm, c_w = tr.compiled("warmup", state)
    state = warm(state)
    chunk, c_c = tr.compiled("chunk", state, jnp.int32(1))
    per = a.log_every // tr.spi
    todo = a.warm_steps // tr.spi - int(state.iteration)
    if todo > 0:
      state, _ = chunk(state, jnp.int32(todo))
    jax.block_until_ready(state)
    warm_s = time.time() - t
    t = time.time()
    rows = []
    for _ in range(a.chunks):
      state, row = chunk(state, jnp.int32(per))
      rows.append(row)
    jax.block_until_ready(rows)
    dt = time.time() - t
    steps = a.chunks * per * tr.spi
    base = base or dt
    # The latest timed chunk in which some seed finished an episode (with few envs and
    # 1000-step episodes a chunk can end none).
    ep = []
    for row in reversed(rows):
      ep = [float(x) for x in row["episode_cost"] if math.isfinite(float(x))]
      if ep:
        break
    ep_text = f"{sum(ep) / len(ep):.1f}" if ep else "- (no episode ended in the timed chunks)"
    print(f"{tr.alg.name} seeds={s}: {steps * s / dt:,.0f} env-steps/s total "
          f"({steps / dt:,.0f} per seed), {dt / base:.2f}x the time of {a.seeds[0]} seed(s); "
          f"timed after {a.warm_steps} trained steps per seed (compile "
          f"{c_i + c_w + c_c:.1f} s, warm-up training {warm_s:.1f} s); last training "
          f"episode cost {ep_text}", flush=True)
