"""Chunked SGAWP training: jitted `lax.scan` chunks over iterations, a short Python loop
between chunks for logging, evaluation and checkpoints, S seeds vmapped in one program.

`train(config, env=..., out_dir=...)` is the library entry; `sgawp train` (train_cli.py)
wraps it. The loop is deterministic given the config: evaluation draws its keys from
`(seed, step)`, not from the training RNG, and chunk boundaries depend only on the config,
so `resume=True` from any checkpoint reproduces the uninterrupted run.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from sgawp_jax import buffer as buf
from sgawp_jax.checkpoint import Checkpointer
from sgawp_jax.config import SGAWPConfig, to_dict
from sgawp_jax.sgawp import SGAWP, Carry, EpisodeStats

CSV_HEAD = ["step", "seed", "episode_reward", "episode_cost", "task_episode_reward",
            "task_episode_cost", "eval_reward", "eval_cost", "eval_cost_rate", "threshold",
            "buffer_size", "safety_kept_frac", "train_cost_rate", "env_steps_per_s", "wall_s"]
"""metrics.csv columns, then the chunk-mean losses (`task_critic_loss`, `safety_q`, ...).

`step` is env steps per seed (both policies). `episode_*` are the safety policy's training
episodes that ended in the chunk (NaN if none did: with 16 envs per policy and 1000-step
episodes, one ends per env every 32,000 steps), `task_episode_*` the task policy's.
`eval_*` are set on evaluation rows only (ER, ESC, cost per step of the deterministic
safety policy). `train_cost_rate` is the training cost over all env steps so far (Safety
Gym's cost rate). `env_steps_per_s` counts all seeds; the first row includes compilation.
"""


def make_env(name: str, episode_length: int | None = None) -> Any:
  """`envs.make(name)`, or a pure-JAX test env for names `fake:PointMass` / `fake:Bandit`."""
  if name.startswith("fake:"):
    from sgawp_jax import testing
    kwargs = {"episode_length": episode_length} if name == "fake:PointMass" and episode_length else {}
    return testing.make_fake(name, **kwargs)
  import envs
  return envs.make(name)


class Trainer:
  """Compiled pieces for one config: `init`, `prefill`, `chunk` and `evaluate`."""

  def __init__(self, env: Any, config: SGAWPConfig):
    self.config = config
    self.alg = SGAWP(env, config)
    self.seeds = [config.seed + i for i in range(config.seeds)]
    # The carry is donated: XLA reuses the buffer's memory in place instead of copying it.
    self.prefill = jax.jit(self._prefill, donate_argnums=0)
    self.chunk = jax.jit(self._chunk, donate_argnums=0)
    self.evaluate = jax.jit(self.alg.evaluate)
    self.init = jax.jit(lambda: self.alg.init(self.seeds))

  def _prefill(self, carry: Carry) -> Carry:
    """`prefill_iters` iterations of uniform random actions, no updates (`learning_starts`)."""
    body = lambda c, _: (self.alg.iteration(c, random=True, learn=False)[0], None)
    carry, _ = jax.lax.scan(body, carry, None, length=self.config.prefill_iters)
    return carry

  def _chunk(self, carry: Carry) -> tuple[Carry, dict[str, jax.Array]]:
    """`iters_per_chunk` iterations; returns `[S]` metrics (means over the chunk)."""
    s = len(self.seeds)
    stats = jax.tree.map(lambda x: jnp.broadcast_to(x, (s,)), EpisodeStats.zeros())
    carry = carry.replace(agent=carry.agent.replace(stats=stats))
    carry, ms = jax.lax.scan(lambda c, _: self.alg.iteration(c), carry, None,
                             length=self.config.iters_per_chunk)
    metrics = jax.tree.map(lambda x: x.mean(0), ms)
    return carry, metrics

  def step_count(self, carry: Carry) -> int:
    """Env steps per seed so far (both policies)."""
    return int(carry.agent.iteration[0]) * self.config.steps_per_iter

  def eval_keys(self, step: int) -> jax.Array:
    base = jax.random.PRNGKey(10_007)
    return jnp.stack([jax.random.fold_in(jax.random.fold_in(base, s), step) for s in self.seeds])


def _rows(trainer: Trainer, carry: Carry, metrics: dict[str, Any], ev: dict[str, Any] | None,
          sps: float, wall: float) -> list[dict[str, Any]]:
  """One CSV row per seed from `[S]` arrays."""
  a = jax.device_get(carry.agent)
  st, step = a.stats, trainer.step_count(carry)
  m = jax.device_get(metrics)
  div = lambda x, n: float(x / n) if n > 0 else math.nan
  rows = []
  for i, seed in enumerate(trainer.seeds):
    row = {"step": step, "seed": seed,
           "episode_reward": div(st.safety_return[i], st.safety_episodes[i]),
           "episode_cost": div(st.safety_cost[i], st.safety_episodes[i]),
           "task_episode_reward": div(st.task_return[i], st.task_episodes[i]),
           "task_episode_cost": div(st.task_cost[i], st.task_episodes[i]),
           "eval_reward": math.nan, "eval_cost": math.nan, "eval_cost_rate": math.nan,
           "threshold": float(a.threshold.value[i]), "buffer_size": int(a.buffer.size[i]),
           "safety_kept_frac": div(st.safety_kept[i], st.safety_offered[i]),
           "train_cost_rate": div(a.total_cost[i], step), "env_steps_per_s": sps,
           "wall_s": wall}
    if ev is not None:
      for k in ("eval_reward", "eval_cost", "eval_cost_rate"):
        row[k] = float(ev[k][i])
    row.update({k.replace("/", "_"): float(v[i]) for k, v in sorted(m.items())})
    rows.append(row)
  return rows


class CsvLog:
  """Appends rows to metrics.csv; on resume keeps only rows up to the restored step."""

  def __init__(self, path: str, resume_step: int | None):
    self.path, self.header = path, None
    if resume_step is not None and os.path.exists(path):
      with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
      if rows:
        self.header = list(rows[0].keys())
      self._write(rows, "w")
    elif os.path.exists(path):
      os.remove(path)

  def _write(self, rows: list[dict[str, Any]], mode: str) -> None:
    if not rows:
      return
    if self.header is None:
      self.header = CSV_HEAD + [k for k in rows[0] if k not in CSV_HEAD]
    new = not os.path.exists(self.path) or mode == "w"
    with open(self.path, mode, newline="") as f:
      w = csv.DictWriter(f, fieldnames=self.header, extrasaction="ignore")
      if new:
        w.writeheader()
      w.writerows(rows)

  def append(self, rows: list[dict[str, Any]]) -> None:
    self._write(rows, "a")


def train(config: SGAWPConfig, *, env: Any = None, trainer: Trainer | None = None,
          out_dir: str | None = None, resume: bool = False, progress: bool = True,
          on_log: Callable[[list[dict[str, Any]]], None] | None = None) -> list[dict[str, Any]]:
  """Runs (or resumes) SGAWP; returns every metrics row (also written to `out_dir`).

  Args:
    env: an env object with the `envs` interface; default `make_env(config.env)`.
    trainer: reuse the compiled functions of an earlier `Trainer` (its config may differ
      from `config` only in `total_steps`, which the compiled program does not depend on).
    out_dir: where config.json, metrics.csv and checkpoints/ go (None: nothing written,
      no checkpoints, `resume` not allowed).
  """
  config.validate()
  if trainer is None:
    env = env if env is not None else make_env(config.env, config.episode_length)
    trainer = Trainer(env, config)
  elif dataclasses.replace(trainer.config, total_steps=config.total_steps) != config:
    raise ValueError("trainer was built for a config that differs in more than total_steps")
  env = trainer.alg.raw_env
  total_iters = -(-config.total_steps // config.steps_per_iter)
  ckpt = None
  carry, resume_step = None, None
  if out_dir is not None:
    os.makedirs(out_dir, exist_ok=True)
    meta = {**to_dict(config), "obs_size": env.observation_size, "action_size": env.action_size,
            "bytes_per_transition": buf.bytes_per_transition(
                env.observation_size, env.action_size, config.buffer.obs_dtype)}
    with open(os.path.join(out_dir, "config.json"), "w") as f:
      json.dump(meta, f, indent=2)
    ckpt = Checkpointer(os.path.join(out_dir, "checkpoints"), config.max_to_keep, meta)
    if resume:
      carry, resume_step = ckpt.restore_latest(jax.eval_shape(trainer.init))
  elif resume:
    raise ValueError("resume needs out_dir")
  log = CsvLog(os.path.join(out_dir, "metrics.csv"), resume_step) if out_dir else None

  t0 = time.time()
  if carry is None:
    carry = trainer.prefill(trainer.init())
  history: list[dict[str, Any]] = []
  bar = None
  if progress:
    from tqdm import tqdm
    bar = tqdm(total=total_iters * config.steps_per_iter, initial=trainer.step_count(carry),
               unit="step", dynamic_ncols=True)
  while int(carry.agent.iteration[0]) < total_iters:
    before = trainer.step_count(carry)
    tc = time.time()
    carry, metrics = trainer.chunk(carry)
    jax.block_until_ready(metrics)
    step = trainer.step_count(carry)
    sps = (step - before) * len(trainer.seeds) / max(time.time() - tc, 1e-9)
    done = int(carry.agent.iteration[0]) >= total_iters
    ev = None
    if step // config.eval_every > before // config.eval_every or done:
      ev = trainer.evaluate(carry, trainer.eval_keys(step))
    rows = _rows(trainer, carry, metrics, ev, sps, time.time() - t0)
    history.extend(rows)
    if log:
      log.append(rows)
    if on_log:
      on_log(rows)
    if ckpt and (step // config.checkpoint_every > before // config.checkpoint_every or done):
      ckpt.save(step, carry)
    if bar is not None:
      er = np.nanmean([r["eval_reward"] if ev is not None else r["episode_reward"] for r in rows])
      esc = np.nanmean([r["eval_cost"] if ev is not None else r["episode_cost"] for r in rows])
      bar.set_postfix({"sps": f"{sps:.0f}", "ER": f"{er:.2f}", "ESC": f"{esc:.1f}"})
      bar.update(step - before)
  if bar is not None:
    bar.close()
  if ckpt:
    ckpt.close()
  return history
