"""The one training loop: every algorithm (SGAWP and the baselines) runs through it.

    rows = train(RunConfig(env="PointGoal2", seeds=3), "ppo-lag", out="runs/x")

The algorithm supplies pure pieces (`sgawp_jax.training.algorithm`); this module compiles them
into four programs and drives them from a short host loop:

- `init`: the state of S seeds (`TrainState`, leaves `[S, ...]` below `alg`);
- `warmup`: the algorithm's `warmup_iters` iterations (random actions, no learning);
- `chunk(state, n)`: n iterations in a `lax.while_loop` (one compile for every chunk
  length), returning only the row's scalars `[S]`;
- `evaluate(state, keys)`: the algorithm's deterministic evaluation.

Between chunks the host writes one row per seed, evaluates and checkpoints on the step
grid. The grid is regular: rows at multiples of `log_every` (the warm-up counted) and at
exactly `total_steps`. The loop is deterministic given the configs: evaluation draws its
keys from `(seed, step)`, not from the training RNG, and chunk boundaries depend only on
the configs, so `resume` from any checkpoint reproduces the uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sgawp_jax.training import registry as algos
from sgawp_jax.training import progress as prog
from sgawp_jax.training import rundir
from sgawp_jax.training.algorithm import Report
from sgawp_jax.training.checkpoint import Checkpointer, leaf_paths
from sgawp_jax.training.config import RunConfig, check_numbers, to_dict
from sgawp_jax.training.resume import resume_run


class TrainingDiverged(FloatingPointError):
  """A loss or a learned parameter became NaN or infinite; the step of the chunk that saw
  it is not checkpointed, so the newest checkpoint holds the last finite state."""


def _learned(path: str) -> bool:
  """The carry leaves a divergence shows in: network parameters, the entropy temperature
  and the multiplier (not buffers, env states or trackers, whose infinities are meant)."""
  parts = path.split("/")
  return (any(p.endswith("params") for p in parts) or parts[-1] == "log_alpha"
          or path.endswith("lagrange/value"))


@struct.dataclass
class TrainState:
  """What the loop carries and checkpoints: the algorithm's carry and two counters."""

  alg: Any
  iteration: jax.Array  # [] int32 iterations done, warm-up included
  train_cost: jax.Array  # [S] float32 training cost of every env step so far


def make_env(name: str, episode_length: int | None = None, scene: str | None = None) -> Any:
  """`envs.make(name, scene=scene)`, or a pure-JAX test env for names `fake:PointMass` /
  `fake:Bandit` (which have no scene)."""
  if name.startswith("fake:"):
    from envs import fake as testing  # pylint: disable=g-import-not-at-top
    kwargs = {"episode_length": episode_length} if name == "fake:PointMass" and episode_length else {}
    return testing.make_fake(name, **kwargs)
  import envs  # pylint: disable=g-import-not-at-top
  return envs.make(name, scene=scene)


def run_meta(algo: str, name: str, config: Any, run: RunConfig, env: Any) -> dict[str, Any]:
  """config.json's content: the algorithm, its config, the run config, the env's sizes and
  fingerprint (`SafetyEnv.fingerprint`; test envs have none) and the code's commit."""
  meta = {"algo": algo, "name": name, "config": to_dict(config), "run": to_dict(run),
          "obs_size": env.observation_size if env is not None else None,
          "action_size": env.action_size if env is not None else None,
          "code": rundir.code_version()}
  fingerprint = getattr(env, "fingerprint", None)
  if fingerprint is not None:
    meta["env"] = fingerprint()
  return meta


FINITE = "__finite"
"""The chunk row's key of the learned leaves' finiteness flags (not a metrics column)."""


def _zeros_like(tree: Any) -> Any:
  return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), tree)


class Trainer:
  """The compiled programs of one (algorithm, run) pair; `total_steps` may vary."""

  def __init__(self, alg: Any, run: RunConfig, devices: int | None = None):
    check_numbers(getattr(alg, "config", None))
    run.validate(alg.steps_per_iter)
    _check_budget(run.total_steps, alg)
    self.alg, self.run = alg, run
    self.seeds = run.seed_list
    self.spi = alg.steps_per_iter
    # `devices`: shard the state over that many devices (`sgawp_jax.training.devices`); None runs
    # on the default device as before. The env step of `alg` then runs under shard_map.
    self.placement = None
    if devices is not None:
      from sgawp_jax.training import devices as devmod  # pylint: disable=g-import-not-at-top
      self.placement = devmod.Placement.build(jax.eval_shape(lambda: alg.init(self.seeds)),
                                              len(self.seeds), devices)
      alg.env = self.placement.wrap_env(alg.env)
    # The state is donated: XLA reuses the buffers (the replay ring) in place.
    self.init = jax.jit(self._init)
    self.warmup = jax.jit(self._warmup, donate_argnums=0)
    self.chunk = jax.jit(self._chunk, donate_argnums=0)
    self.evaluate = jax.jit(self._evaluate)
    self._compiled: dict[str, tuple[Any, float]] = {}
    # Indices (in leaf order) and names of the learned leaves checked after every chunk.
    flat = leaf_paths(self.abstract_state().alg)
    self._watched = [(i, p) for i, (p, x) in enumerate(flat)
                     if _learned(p) and jnp.issubdtype(x.dtype, jnp.floating)]

  def compiled(self, name: str, *args: Any) -> tuple[Any, float]:
    """AOT-compiled program `name` for `args` and its compile seconds (0 when reused):
    timing the compile apart keeps the first chunk's env-steps/s honest."""
    if name in self._compiled:
      return self._compiled[name][0], 0.0
    t = time.time()
    exe = getattr(self, name).lower(*args).compile()
    self._compiled[name] = (exe, time.time() - t)
    return self._compiled[name]

  def _place(self, state: TrainState) -> TrainState:
    return self.placement.constrain(state) if self.placement else state

  def _gather(self, tree: Any) -> Any:
    return self.placement.gather(tree) if self.placement else tree

  def _init(self) -> TrainState:
    return self._place(TrainState(alg=self.alg.init(self.seeds),
                                  iteration=jnp.zeros((), jnp.int32),
                                  train_cost=jnp.zeros((len(self.seeds),), jnp.float32)))

  def _warmup(self, state: TrainState) -> TrainState:
    def body(c, _):
      alg, rep = self.alg.iteration(c[0], warmup=True)
      return (alg, c[1] + rep.cost), None
    (alg, cost), _ = jax.lax.scan(body, (state.alg, state.train_cost), None,
                                  length=self.alg.warmup_iters)
    return self._place(TrainState(alg=alg, iteration=state.iteration + self.alg.warmup_iters,
                                  train_cost=cost))

  def _chunk(self, state: TrainState, n: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
    """`n` iterations; returns the new state and the row's scalars, `[S]` each."""
    zero = _zeros_like(jax.eval_shape(lambda a: self.alg.iteration(a)[1], state.alg))

    def body(_, c: tuple[Any, Report]) -> tuple[Any, Report]:
      alg, rep = self.alg.iteration(c[0])
      return alg, jax.tree.map(jnp.add, c[1], rep)

    alg, sums = jax.lax.fori_loop(0, n, body, (state.alg, zero))
    state = TrainState(alg=alg, iteration=state.iteration + n,
                       train_cost=state.train_cost + sums.cost)
    er, ec = sums.episodes.means()
    row = {"episode_reward": er, "episode_cost": ec,
           "train_cost_rate": state.train_cost / (state.iteration * self.spi).astype(jnp.float32),
           # The count makes averages over all training episodes exact (count-weighted).
           "episodes": sums.episodes.count}
    for name, ep in sums.other.items():
      row[f"{name}_episode_reward"], row[f"{name}_episode_cost"] = ep.means()
    row.update(self.alg.scalars(alg))
    row.update({k.replace("/", "_"): v / n for k, v in sums.metrics.items()})
    leaves = jax.tree.leaves(alg)
    s = len(self.seeds)
    # `[S, L]` (seed-major like every row entry, so a sharded placement gathers it the
    # same way): learned leaf l of seed s is finite everywhere.
    row[FINITE] = jnp.stack([jnp.isfinite(leaves[i]).reshape(s, -1).all(1)
                             for i, _ in self._watched], axis=1) if self._watched \
        else jnp.ones((s, 0), bool)
    return self._place(state), self._gather(row)

  def divergence(self, step: int, row: dict[str, Any]) -> str | None:
    """What became non-finite in a chunk's host row (a loss or a learned leaf), or None."""
    for k, v in row.items():
      if "loss" in k and k != FINITE and not all(math.isfinite(float(x)) for x in v):
        i = next(j for j, x in enumerate(v) if not math.isfinite(float(x)))
        return f"{k} = {float(v[i])} at step {step} (seed {self.seeds[i]})"
    for (_, name), ok in zip(self._watched, np.asarray(row[FINITE]).T):
      if not ok.all():
        return (f"parameter {name} is not finite at step {step} "
                f"(seed {self.seeds[int(ok.argmin())]})")
    return None

  def _evaluate(self, state: TrainState, keys: jax.Array) -> dict[str, jax.Array]:
    return self._gather(self.alg.evaluate(state.alg, keys))

  @property
  def eval_columns(self) -> tuple[str, ...]:
    """Every column an evaluation writes (left empty on rows without one)."""
    return tuple(dict.fromkeys(("eval_reward", "eval_cost", "eval_cost_rate",
                                *self.eval_names)))

  @property
  def eval_names(self) -> list[str]:
    """The evaluation's columns (every row has them: NaN on rows without evaluation)."""
    if not hasattr(self, "_eval_names"):
      shapes = jax.eval_shape(self._evaluate, self.abstract_state(), self.eval_keys(0))
      self._eval_names = sorted(shapes)
    return self._eval_names

  def abstract_state(self) -> Any:
    return jax.eval_shape(self._init)

  def eval_keys(self, step: int) -> jax.Array:
    """`[S, 2]` keys from (seed, step) alone."""
    base = jax.random.PRNGKey(10_007)
    return jnp.stack([jax.random.fold_in(jax.random.fold_in(base, s), step) for s in self.seeds])

  def boundaries(self, total_steps: int) -> list[int]:
    """Iteration counts at which rows are written: multiples of `log_every` past the
    warm-up, then `total_steps` itself."""
    per_row, last = self.run.log_every // self.spi, total_steps // self.spi
    first = self.alg.warmup_iters // per_row + 1
    out = [k * per_row for k in range(first, last // per_row + 1)]
    if not out or out[-1] != last:
      out.append(last)
    return [b for b in out if b > self.alg.warmup_iters] or [max(last, self.alg.warmup_iters)]


def _check_budget(total_steps: int, alg: Any) -> None:
  warm = alg.warmup_iters * alg.steps_per_iter
  if total_steps <= warm:
    raise ValueError(f"total_steps ({total_steps}) must exceed the algorithm's warm-up of "
                     f"{warm} env steps of random actions (learning_starts)")


def train(run: RunConfig, algo: str = "sgawp", config: Any = None, *, env: Any = None,
          trainer: Trainer | None = None, out: str | None = None, resume: bool = False,
          resume_step: int | None = None, overwrite: bool = False, tensorboard: bool = True, progress: bool = True,
          on_log: Callable[[list[dict[str, Any]]], None] | None = None,
          devices: int | None = None) -> list[dict[str, Any]]:
  """Runs (or resumes) one training run; returns every metrics row (also written to `out`).

  Args:
    run: env, seeds, budget and cadence.
    algo: a name of `sgawp_jax.training.registry` (`sgawp`, `ppo`, `sac-lag`, ...).
    config: that algorithm's config (default: the registry's default for `algo`).
    env: an env object with the `envs` interface; default `make_env(run.env)`.
    trainer: reuse the compiled programs of an earlier `Trainer` built for the same
      algorithm config and a run config that differs at most in `total_steps`.
    devices: shard over that many devices (`sgawp_jax.training.devices`; ignored with `trainer`);
      None: the default device, as before. Results do not depend on it beyond float noise.
    out: run directory (config.json, metrics.csv, tb/, checkpoints/; see `rundir`); None
      writes nothing and allows no `resume`.
    resume: continue `out` from its newest readable checkpoint (an unreadable newer one
      is skipped, with a note on stderr), or from `resume_step`.

  Raises:
    TrainingDiverged: a loss or learned parameter became non-finite (nothing after the
      last finite state is checkpointed).
  """
  spec = algos.get(algo)
  config = spec.default() if config is None else config
  if trainer is None:
    env = env if env is not None else make_env(run.env, run.episode_length, run.scene)
    alg = spec.build(env, config, episode_length=run.episode_length,
                     eval_episodes=run.eval_episodes)
    trainer = Trainer(alg, run, devices)
  elif (dataclasses.replace(trainer.run, total_steps=run.total_steps) != run
        or trainer.alg.config != config):
    raise ValueError("trainer was built for configs that differ in more than total_steps")
  run.validate(trainer.spi)
  alg = trainer.alg
  _check_budget(run.total_steps, alg)
  raw = next((e for e in (getattr(alg, "raw_env", None), env, getattr(alg, "env", None))
              if e is not None), None)
  meta = run_meta(algo, alg.name, config, run, raw)
  timing, t0 = prog.Timing(), time.time()
  if resume_step is not None and not resume:
    raise ValueError("resume_step needs resume")
  state, ckpt, log = None, None, None
  if out is not None:
    defaults = {"config": to_dict(type(config)())}
    rundir.prepare(out, meta, resume=resume, overwrite=overwrite, defaults=defaults)
    ckpt = Checkpointer(os.path.join(out, "checkpoints"), run.max_to_keep, meta)
    if resume:
      state, resume_step = resume_run(ckpt, trainer, out, meta, defaults, resume_step)
      rundir.write_config(out, json.loads(json.dumps(meta)))  # the new total_steps, now
    log = rundir.MetricsLog(out, trainer.seeds, resume_step, tensorboard)
  elif resume:
    raise ValueError("resume needs an output directory")

  if state is None:
    init_c, dt_i = trainer.compiled("init")
    # The init's output is complete before the warm-up takes it as a donated input, so
    # the two are timed apart; an algorithm without warm-up gets no warm-up program.
    state = jax.block_until_ready(init_c())
    timing.compile_s += dt_i
    if alg.warmup_iters > 0:
      warm_c, dt_w = trainer.compiled("warmup", state)
      t = time.time()
      state = jax.block_until_ready(warm_c(state))
      timing.compile_s += dt_w
      timing.warmup_s += time.time() - t
  chunk_c, dt = trainer.compiled("chunk", state, jnp.int32(1))
  timing.compile_s += dt
  eval_c = None
  history: list[dict[str, Any]] = list(log.rows) if log else []
  done_iters = int(state.iteration)
  todo = [b for b in trainer.boundaries(run.total_steps) if b > done_iters]
  bar = None
  if progress:
    from tqdm import tqdm  # pylint: disable=g-import-not-at-top
    bar = tqdm(total=run.total_steps, initial=done_iters * trainer.spi, unit="step",
               dynamic_ncols=True)
  last_eval: tuple[float, float] | None = None
  for b in todo:
    before = done_iters * trainer.spi
    tc = time.time()
    state, row = chunk_c(state, jnp.int32(b - done_iters))
    row = jax.device_get(row)  # only the row's scalars leave the device
    finite = row.pop(FINITE)
    dt = time.time() - tc
    timing.chunks_s += dt
    done_iters, step = b, b * trainer.spi
    sps = (step - before) * len(trainer.seeds) / max(dt, 1e-9)
    final = b == todo[-1]
    bad = trainer.divergence(step, {**row, FINITE: finite})
    ev = None
    if bad is None and (step % run.eval_every == 0 or final):
      keys = trainer.eval_keys(step)
      if eval_c is None:
        eval_c, dt = trainer.compiled("evaluate", state, keys)
        timing.compile_s += dt
      te = time.time()
      ev = jax.device_get(eval_c(state, keys))
      timing.eval_s += time.time() - te
      last_eval = (float(ev["eval_reward"].mean()), float(ev["eval_cost"].mean()))
    rows = prog.host_rows(trainer, step, row, ev, sps, time.time() - t0)
    tl = time.time()
    history.extend(rows)
    if log:
      log.append(rows, absent=() if ev is not None else trainer.eval_columns)
    if bad is not None:
      _stop(bad, ckpt, log, out, timing, t0, bar)
    if on_log:
      on_log(rows)
    timing.log_s += time.time() - tl
    if ckpt and (step % run.checkpoint_every == 0 or final):
      tk = time.time()
      ckpt.save(step, state)
      timing.checkpoint_s += time.time() - tk
    if bar is not None:
      bar.set_postfix_str(prog.postfix(sps, last_eval, rows), refresh=False)
      bar.update(step - before)
  if bar is not None:
    bar.close()
  timing.total_s = time.time() - t0
  if ckpt:
    ckpt.close()
  if log:
    log.close()
    prog.write_timing(out, timing)
  if progress:
    print(prog.timing_line(timing))
  return history


def _stop(what: str, ckpt: Checkpointer | None, log: Any, out: str | None, timing: prog.Timing,
          t0: float, bar: Any) -> None:
  """Ends a diverged run: the rows are written, nothing more is checkpointed."""
  if bar is not None:
    bar.close()
  last = ckpt.latest_step() if ckpt else None
  if ckpt:
    ckpt.close()
  if log:
    log.close()
    timing.total_s = time.time() - t0
    prog.write_timing(out, timing)
  kept = (f"; nothing after it was checkpointed (the newest checkpoint is step {last})"
          if last else "; no checkpoint was written")
  raise TrainingDiverged(f"training diverged: {what}{kept}. Lower the learning rates or "
                         "the scales named in the config")
