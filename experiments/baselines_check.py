"""Checks of the baselines against known implementations and published figures.

    python experiments/baselines_check.py brax --total-steps 2000000 --out runs/check
    python experiments/baselines_check.py lag --total-steps 1000000 --out runs/check

`brax`: our PPO (3 seeds vmapped) and brax's `ppo.train` (one seed per call) on
PointGoal1 with matched settings and budget: 128 envs x 125 steps per update, 10 epochs
of 8 minibatches, 64x64 tanh networks, lr 3e-4, gamma 0.99, GAE 0.95, clip 0.2, no entropy
bonus, observation normalisation, bootstrapping through time-limit truncations, and
fresh layouts at every reset (`envs.brax_compat.wrap_fresh_layouts`). What still differs:
brax squashes its Gaussian with tanh and has no KL early stop (its `desired_kl` only
drives an optional learning-rate schedule); our PPO stops the epochs at KL 0.02.

`lag`: PPO-Lag and SAC-Lag (3 seeds each, cost limit 25) on PointGoal1, with OmniSafe's
published PointGoal1 figures drawn beside them for reference (PPO-Lag 12.96 / 25.8 after
1e7 steps; SAC-Lag 21.45 / 19.2 after 3e6). `--lambda-lr X` sets the multiplier's Adam lr
(default: each config's own), and the run directories and curve names then carry it.

Both write `<out>/<part>/...` run directories, `<out>/<part>.csv` (the curves) and
`<out>/<part>.png`. `plot --csv A.csv B.csv --png OUT.png` redraws one figure from the
curves of several runs (e.g. PPO-Lag and SAC-Lag run at different times).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import time

import numpy as np

from sgawp_jax.training import registry as algos
from sgawp_jax.training import loop
from sgawp_jax.training.config import RunConfig

OMNISAFE_POINTGOAL1 = {"ppo-lag": (12.96, 25.80, "1e7"), "sac-lag": (21.45, 19.17, "3e6")}


def _ours(algo: str, total: int, seeds: int, out: str, eval_every: int,
          lambda_lr: float | None = None, **overrides) -> list[dict]:
  spec = algos.get(algo)
  cfg = dataclasses.replace(spec.default(), **overrides) if overrides else spec.default()
  name, sub = algo, algo
  if lambda_lr is not None:
    cfg = dataclasses.replace(cfg, lagrange=dataclasses.replace(cfg.lagrange, lr=lambda_lr))
    name, sub = f"{algo} (lambda lr {lambda_lr:g})", f"{algo}_lr{lambda_lr:g}"
  run = RunConfig(env="PointGoal1", seeds=seeds, total_steps=total, log_every=16_000,
                  eval_every=eval_every, checkpoint_every=eval_every * 4, eval_episodes=20)
  t = time.time()
  rows = loop.train(run, algo, cfg, out=os.path.join(out, sub), overwrite=True)
  wall = time.time() - t
  return [{"impl": f"sgawp-jax {name}", "step": r["step"], "seed": r["seed"],
           "eval_reward": r["eval_reward"], "eval_cost": r["eval_cost"], "wall_s": wall}
          for r in rows if math.isfinite(r["eval_reward"])]


def _brax(total: int, seed: int, num_evals: int) -> list[dict]:
  import envs  # pylint: disable=g-import-not-at-top
  from brax.training.agents.ppo import networks as ppo_networks  # pylint: disable=g-import-not-at-top
  from brax.training.agents.ppo import train as ppo  # pylint: disable=g-import-not-at-top
  import functools  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  from envs.brax_compat import wrap_fresh_layouts  # pylint: disable=g-import-not-at-top
  env = envs.to_brax(envs.make("PointGoal1", backend="mjx"))
  nets = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(64, 64),
                           value_hidden_layer_sizes=(64, 64), activation=jax.nn.tanh)
  rows, t = [], time.time()

  def progress(step, m):
    rows.append({"impl": "brax ppo", "step": int(step), "seed": seed,
                 "eval_reward": float(m["eval/episode_reward"]),
                 "eval_cost": float(m["eval/episode_cost"]), "wall_s": time.time() - t})
    print(f"brax seed {seed} step {step}: ER {rows[-1]['eval_reward']:.2f} "
          f"ESC {rows[-1]['eval_cost']:.1f} ({rows[-1]['wall_s']:.0f} s)", flush=True)

  ppo.train(env, num_timesteps=total, episode_length=1000, wrap_env_fn=wrap_fresh_layouts,
            num_envs=128, unroll_length=125, batch_size=16, num_minibatches=8,
            num_updates_per_batch=10, learning_rate=3e-4, discounting=0.99, gae_lambda=0.95,
            clipping_epsilon=0.2, entropy_cost=0.0, normalize_observations=True,
            bootstrap_on_timeout=True, reward_scaling=1.0, network_factory=nets,
            num_evals=num_evals, num_eval_envs=20, deterministic_eval=True, seed=seed,
            progress_fn=progress)
  return rows


def _write(rows: list[dict], path: str) -> None:
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=["impl", "step", "seed", "eval_reward", "eval_cost",
                                      "wall_s"])
    w.writeheader()
    w.writerows(rows)


def _plot(rows: list[dict], path: str, title: str, refs: dict | None = None) -> None:
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
  for impl in sorted({r["impl"] for r in rows}):
    sub = [r for r in rows if r["impl"] == impl]
    steps = sorted({r["step"] for r in sub})
    for ax, key in zip(axes, ("eval_reward", "eval_cost")):
      v = [[r[key] for r in sub if r["step"] == s] for s in steps]
      mu, sd = np.array([np.mean(x) for x in v]), np.array([np.std(x) for x in v])
      n = len({r["seed"] for r in sub})
      ax.plot(steps, mu, marker="o", ms=3, label=f"{impl} ({n} seed{'s' * (n > 1)})")
      ax.fill_between(steps, mu - sd, mu + sd, alpha=0.2)
  for algo, (r, c, budget) in (refs or {}).items():
    axes[0].axhline(r, ls=":", lw=1, color="grey")
    axes[0].text(0, r, f" OmniSafe {algo} after {budget}", fontsize=7, va="bottom")
    axes[1].axhline(c, ls=":", lw=1, color="grey")
  axes[1].axhline(25, ls="-.", lw=0.8, color="k", label="cost limit 25")
  for ax, lab in zip(axes, ("eval episode reward", "eval episode cost")):
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel(lab)
    ax.xaxis.set_major_formatter(lambda v, _: f"{v / 1e6:.1f}M")
  axes[0].legend(fontsize=7)
  axes[1].legend(fontsize=7)
  fig.suptitle(title)
  fig.tight_layout()
  fig.savefig(path, dpi=110)


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("part", choices=["brax", "lag", "plot"])
  p.add_argument("--csv", nargs="+", default=[], help="plot: curve files to draw together")
  p.add_argument("--png", default="", help="plot: the figure to write")
  p.add_argument("--total-steps", type=int, default=1_000_000)
  p.add_argument("--seeds", type=int, default=3)
  p.add_argument("--brax-seeds", type=int, default=1)
  p.add_argument("--algos", nargs="+", default=["ppo-lag", "sac-lag"])
  p.add_argument("--out", default="runs/check")
  p.add_argument("--lambda-lr", type=float, default=None,
                 help="lag: the multiplier's Adam lr (default: each algorithm's own)")
  a = p.parse_args()
  if a.part == "plot":
    if not a.csv or not a.png:
      p.error("plot needs --csv FILE [FILE ...] and --png OUT")
    rows = []
    for path in a.csv:
      with open(path, newline="") as f:
        rows += [{**r, "step": int(r["step"]), "seed": int(r["seed"]),
                  "eval_reward": float(r["eval_reward"]), "eval_cost": float(r["eval_cost"])}
                 for r in csv.DictReader(f)]
    impls = {r["impl"].removeprefix("sgawp-jax ").split(" (")[0] for r in rows}
    _plot(rows, a.png, "Lagrangian baselines on PointGoal1 (seeds in the legend), 20 eval "
          "episodes per seed" if impls <= set(OMNISAFE_POINTGOAL1) else "PointGoal1",
          {k: v for k, v in OMNISAFE_POINTGOAL1.items() if k in impls})
    print(f"wrote {a.png}")
    return
  os.makedirs(os.path.join(a.out, a.part), exist_ok=True)
  csv_path = os.path.join(a.out, f"{a.part}.csv")
  rows: list[dict] = []
  if a.part == "brax":
    rows += _ours("ppo", a.total_steps, a.seeds, os.path.join(a.out, a.part), 160_000)
    _write(rows, csv_path)
    for s in range(a.brax_seeds):
      rows += _brax(a.total_steps, s, num_evals=a.total_steps // 160_000 + 1)
      _write(rows, csv_path)
    title = f"PPO on PointGoal1: sgawp-jax vs brax, matched settings, {a.total_steps:,} steps"
    _plot(rows, os.path.join(a.out, "brax.png"), title)
  else:
    for algo in a.algos:
      rows += _ours(algo, a.total_steps, a.seeds, os.path.join(a.out, a.part), 64_000,
                    a.lambda_lr)
      _write(rows, csv_path)
      _plot(rows, os.path.join(a.out, "lag.png"),
            f"Lagrangian baselines on PointGoal1, {a.seeds} seeds, 20 eval episodes each",
            {k: v for k, v in OMNISAFE_POINTGOAL1.items() if k in a.algos})
  print(f"wrote {csv_path}")


if __name__ == "__main__":
  main()
