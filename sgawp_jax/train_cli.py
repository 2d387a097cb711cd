"""`sgawp train` and `sgawp bench train`: the command-line entries (tyro).

    sgawp train --algo sgawp --task-learner ddpg --safety-learner ddpg --env PointGoal2 \
        --seeds 3 --total-steps 1000000 --out runs/x [--resume]
    sgawp bench train --env PointGoal2
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import tyro

from sgawp_jax.config import LEARNERS, PRESETS, SGAWPConfig, make_config


@dataclass(frozen=True)
class TrainArgs:
  """Train SGAWP (task + conservative safety policy) on one env, S seeds in one program."""

  algo: str = "sgawp"
  """Algorithm; only `sgawp` (the task and safety learners are chosen below)."""
  task_learner: str = "sac"
  """Task (behaviour) policy learner: sac or ddpg."""
  safety_learner: str = "ddpg"
  """Safety (target) policy learner with the conservative critic: sac or ddpg."""
  combo: str | None = None
  """The paper's name instead of the two learners, e.g. DDPG-SPDDPG."""
  env: str = "PointGoal2"
  """Env name for `envs.make` (or fake:PointMass / fake:Bandit for tests)."""
  seeds: int = 1
  """Runs vmapped in one program; run i uses seed `seed + i`."""
  seed: int = 0
  total_steps: int = SGAWPConfig.total_steps
  """Env steps per seed (task and safety envs together)."""
  out: str = "runs/sgawp"
  """Output folder: config.json, metrics.csv, checkpoints/."""
  resume: bool = False
  """Continue from the last checkpoint in `out`."""
  num_envs: int = SGAWPConfig.num_envs
  """Envs per policy."""
  updates_per_iter: int = SGAWPConfig.updates_per_iter
  """Gradient updates of each learner (and the ICM) per iteration of 2 * num_envs steps."""
  learning_starts: int = SGAWPConfig.learning_starts
  """Env steps of uniform random actions before learning starts."""
  log_every: int = SGAWPConfig.log_every
  """Env steps per jitted chunk = per metrics row (rounded to whole iterations)."""
  eval_every: int = SGAWPConfig.eval_every
  """Env steps between deterministic evaluations of the safety policy."""
  eval_episodes: int = SGAWPConfig.eval_episodes
  """Evaluation episodes per seed (run in parallel)."""
  checkpoint_every: int = SGAWPConfig.checkpoint_every
  """Env steps between orbax checkpoints (and one at the end)."""
  episode_length: int | None = None
  """Override of the env's episode length."""
  buffer_capacity: int | None = None
  """Replay capacity per seed (default 200000 transitions)."""
  hidden: tuple[int, ...] | None = None
  """Hidden widths of both learners (default 128 128)."""
  batch_size: int | None = None
  """Batch size of both learners (default 128)."""
  curiosity: bool = True
  """Curiosity (ICM intrinsic reward); --no-curiosity for the ablation."""
  threshold_k: int | None = None
  """K episodes per three-point threshold update."""
  progress: bool = True
  """tqdm progress bar with env-steps/s, ER and ESC."""


def config_from_args(args: TrainArgs) -> SGAWPConfig:
  """The resolved `SGAWPConfig`; ValueError on bad names or sizes."""
  if args.algo != "sgawp":
    raise ValueError(f"unknown algo {args.algo!r}; only 'sgawp' is implemented")
  task, safety = args.task_learner, args.safety_learner
  if args.combo is not None:
    if args.combo not in PRESETS:
      raise ValueError(f"unknown combination {args.combo!r}; choose one of {sorted(PRESETS)}")
    task, safety = PRESETS[args.combo]
  for n in (task, safety):
    if n not in LEARNERS:
      raise ValueError(f"unknown learner {n!r}; choose one of {LEARNERS}")
  cfg = make_config(task, safety, env=args.env, seeds=args.seeds, seed=args.seed,
                    total_steps=args.total_steps, num_envs=args.num_envs,
                    updates_per_iter=args.updates_per_iter,
                    learning_starts=args.learning_starts, log_every=args.log_every,
                    eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                    checkpoint_every=args.checkpoint_every, episode_length=args.episode_length)
  learner_kw = {k: v for k, v in (("hidden", args.hidden), ("batch_size", args.batch_size))
                if v is not None}
  rep = dataclasses.replace
  cfg = rep(cfg, task=rep(cfg.task, **learner_kw), safety=rep(cfg.safety, **learner_kw),
            curiosity=rep(cfg.curiosity, enabled=args.curiosity))
  if args.buffer_capacity is not None:
    cfg = rep(cfg, buffer=rep(cfg.buffer, capacity=args.buffer_capacity))
  if args.threshold_k is not None:
    cfg = rep(cfg, threshold=rep(cfg.threshold, k_episodes=args.threshold_k))
  cfg.validate()
  return cfg


def train_main(argv: Sequence[str]) -> None:
  """`sgawp train ...`."""
  from sgawp_jax.train import train
  args = tyro.cli(TrainArgs, args=list(argv), prog="sgawp train")
  cfg = config_from_args(args)
  rows = train(cfg, out_dir=args.out, resume=args.resume, progress=args.progress)
  if rows:
    last = [r for r in rows if r["step"] == rows[-1]["step"]]
    er = sum(r["eval_reward"] for r in last) / len(last)
    esc = sum(r["eval_cost"] for r in last) / len(last)
    print(f"{cfg.name} on {cfg.env}: step {last[0]['step']}, eval ER {er:.2f}, ESC {esc:.1f} "
          f"(mean of {len(last)} seeds); wrote {args.out}")


@dataclass(frozen=True)
class BenchArgs:
  """End-to-end SGAWP training throughput (all updates included) and learner update rate."""

  env: str = "PointGoal2"
  task_learner: str = "sac"
  safety_learner: str = "ddpg"
  chunks: int = 3
  """Timed chunks per measurement (after one compile-and-warm-up chunk)."""
  seeds: tuple[int, ...] = (1, 3)
  """Seed counts to measure (vmapped in one program)."""
  learner_updates: int = 200
  """Updates per timed scan in the learner micro-benchmark (batch 256, 256x256)."""


def _bench_learner(algo: str, obs_size: int, action_size: int, n: int) -> float:
  """Updates/s of one learner at batch 256, 256x256 networks, batch drawn by index."""
  from sgawp_jax import buffer as buf
  from sgawp_jax import learners
  from sgawp_jax.config import LearnerConfig
  mod = learners.get(algo)
  spec = learners.Spec(obs_size, action_size)
  state = mod.init(jax.random.PRNGKey(0), spec,
                   LearnerConfig(algo=algo, hidden=(256, 256), batch_size=256, conservative=True))
  b = buf.init(10_000, obs_size, action_size)
  b = b.replace(size=jnp.asarray(10_000, jnp.int32))

  @jax.jit
  def run(state, key):
    def body(s, k):
      k1, k2 = jax.random.split(k)
      return mod.update(s, buf.sample(b, k1, 256), k2)[0], None
    return jax.lax.scan(body, state, jax.random.split(key, n))[0]

  state = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))
  t = time.time()
  jax.block_until_ready(run(state, jax.random.PRNGKey(2)))
  return n / (time.time() - t)


def bench_train_main(argv: Sequence[str]) -> None:
  """`sgawp bench train --env NAME`: prints env-steps/s and updates/s."""
  from sgawp_jax.train import Trainer, make_env
  args = tyro.cli(BenchArgs, args=list(argv), prog="sgawp bench train")
  env = make_env(args.env)
  print(f"env {args.env}: obs {env.observation_size}, act {env.action_size}; "
        f"{jax.devices()[0].device_kind}, {jax.device_count()} device(s)")
  base = None
  for s in args.seeds:
    cfg = make_config(args.task_learner, args.safety_learner, env=args.env, seeds=s,
                      learning_starts=0)
    tr = Trainer(env, cfg)
    t = time.time()
    carry, m = tr.chunk(tr.init())
    jax.block_until_ready(m)
    compile_s = time.time() - t
    t = time.time()
    for _ in range(args.chunks):
      carry, m = tr.chunk(carry)
    jax.block_until_ready(m)
    dt = time.time() - t
    steps = args.chunks * cfg.iters_per_chunk * cfg.steps_per_iter
    ups = args.chunks * cfg.iters_per_chunk * cfg.updates_per_iter
    sps = steps * s / dt
    base = base or dt
    print(f"{cfg.name} seeds={s}: {sps:,.0f} env-steps/s total ({steps / dt:,.0f} per seed), "
          f"{ups * s / dt:,.0f} updates/s per learner, {dt / base:.2f}x the time of "
          f"{args.seeds[0]} seed(s); config num_envs={cfg.num_envs}/policy, "
          f"updates_per_iter={cfg.updates_per_iter}, hidden={cfg.task.hidden}, "
          f"batch={cfg.task.batch_size}; first chunk incl. compile {compile_s:.1f}s")
  for algo in sorted({args.task_learner, args.safety_learner}):
    u = _bench_learner(algo, env.observation_size, env.action_size, args.learner_updates)
    print(f"learner {algo} (conservative), batch 256, 256x256: {u:,.0f} updates/s")
