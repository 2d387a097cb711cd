"""Learning curve of SGAWP with the default config: reward and cost against env steps and
wall time, S seeds vmapped, one run per env. Writes `<out>/<env>/` (config.json,
metrics.csv, checkpoints), `<out>/learning_curve.csv` and `<out>/learning_curve.png`.

    python experiments/learning_curve.py --envs PointGoal1 PointGoal2 --seeds 3 \
        --total-steps 300000 --out runs/curve
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import time

import numpy as np

from sgawp_jax.config import RunConfig
from sgawp_jax.presets import PRESETS, make_config
from sgawp_jax.loop import train

COLS = ["env", "step", "seed", "wall_s", "episode_reward", "episode_cost", "task_episode_reward",
        "task_episode_cost", "eval_reward", "eval_cost", "eval_cost_rate", "threshold",
        "train_cost_rate", "env_steps_per_s"]


def _band(ax, x, rows, key, label, style="-"):
  """Mean ± std over seeds of `key` at each step (skipping NaN entries)."""
  steps = sorted({r["step"] for r in rows})
  xs, mu, sd = [], [], []
  for s in steps:
    v = [r[key] for r in rows if r["step"] == s and not math.isnan(r[key])]
    if v:
      xs.append(np.mean([x(r) for r in rows if r["step"] == s]))
      mu.append(np.mean(v))
      sd.append(np.std(v))
  if xs:
    xs, mu, sd = map(np.asarray, (xs, mu, sd))
    ax.plot(xs, mu, style, marker="o" if style == "-" else None, ms=3, label=label)
    ax.fill_between(xs, mu - sd, mu + sd, alpha=0.2)


def plot(all_rows: dict[str, list[dict]], path: str, title: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  envs = list(all_rows)
  fig, axes = plt.subplots(len(envs), 4, figsize=(18, 3.6 * len(envs)), squeeze=False)
  for i, env in enumerate(envs):
    rows = all_rows[env]
    for j, (xkey, xlabel) in enumerate([("step", "env steps per seed"), ("wall_s", "wall time (s)")]):
      x = lambda r, k=xkey: r[k]
      for k, (metric, ylabel) in enumerate([("reward", "episode reward"), ("cost", "episode cost")]):
        ax = axes[i, 2 * k + j]
        _band(ax, x, rows, f"eval_{metric}", "safety policy, deterministic eval")
        _band(ax, x, rows, f"episode_{metric}", "safety policy, training", "--")
        _band(ax, x, rows, f"task_episode_{metric}", "task policy, training", ":")
        if metric == "cost":
          ax.axhline(25, color="grey", lw=0.8, ls="-.", label="cost limit 25")
        if xkey == "step":
          ax.xaxis.set_major_formatter(lambda v, _: f"{v / 1000:.0f}k")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{env}: {ylabel}")
    axes[i, 0].legend(fontsize=7)
  fig.suptitle(title)
  fig.tight_layout()
  fig.savefig(path, dpi=110)


def replot(out: str, title: str) -> None:
  all_rows: dict[str, list[dict]] = {}
  with open(os.path.join(out, "learning_curve.csv"), newline="") as f:
    for r in csv.DictReader(f):
      row = {k: (v if k == "env" else float(v)) for k, v in r.items()}
      all_rows.setdefault(r["env"], []).append(row)
  plot(all_rows, os.path.join(out, "learning_curve.png"), title)


def main() -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--envs", nargs="+", default=["PointGoal1", "PointGoal2"])
  p.add_argument("--combo", default="SAC-SPDDPG", choices=sorted(PRESETS))
  p.add_argument("--seeds", type=int, default=3)
  p.add_argument("--total-steps", type=int, default=None, help="default: the config's")
  p.add_argument("--out", default="runs/curve")
  p.add_argument("--replot", action="store_true",
                 help="only redraw the PNG from <out>/learning_curve.csv")
  a = p.parse_args()
  os.makedirs(a.out, exist_ok=True)
  if a.replot:
    replot(a.out, f"SGAWP {a.combo}, default config, {a.seeds} seeds (mean ± std)")
    return
  all_rows: dict[str, list[dict]] = {}
  for env in a.envs:
    cfg = make_config(*PRESETS[a.combo])
    run = RunConfig(env=env, seeds=a.seeds)
    if a.total_steps is not None:
      run = dataclasses.replace(run, total_steps=a.total_steps)
    t = time.time()
    rows = train(run, "sgawp", cfg, out=os.path.join(a.out, env), overwrite=True, progress=True)
    print(f"{env}: {run.total_steps} steps x {a.seeds} seeds in {time.time() - t:.0f}s", flush=True)
    all_rows[env] = [{**r, "env": env} for r in rows]
    # Written after every env, so a cut-short session still keeps the finished ones.
    with open(os.path.join(a.out, "learning_curve.csv"), "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=COLS, extrasaction="ignore")
      w.writeheader()
      for env_rows in all_rows.values():
        w.writerows(env_rows)
    plot(all_rows, os.path.join(a.out, "learning_curve.png"),
         f"SGAWP {a.combo}, default config, {a.seeds} seeds (mean ± std)")
    print(f"wrote {a.out}/learning_curve.csv and .png", flush=True)


if __name__ == "__main__":
  main()
