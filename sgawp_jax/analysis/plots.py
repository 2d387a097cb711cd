"""`sgawp plot runs/<sweep>`: the paper's figures from a sweep's results, PNG and PDF.

- `curve_reward`, `curve_cost` (Figs. 5, 6): episode reward / cost of the evaluated
  policy's training episodes (SGAWP: the safety policy) against env steps per seed; per
  seed the chunk's mean over the episodes that ended in it (metrics.csv), then the mean
  over seeds with a ±1 std band. One panel per env on the robot (rows) x task (columns)
  grid; the cost panels carry the cost limit as a dashed line.
- `box_reward`, `box_cost` (Figs. 7, 8): per env, one box per algorithm over the
  *per-episode* returns / costs of the final deterministic evaluation (final_eval.json:
  every seed's episodes pooled; the orange line is the median, the box the 25-75 %
  range, as in the paper). The paper's boxes are over training; the training log holds
  chunk means, not episodes, so the boxes here use the episodes we do have one by one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
from typing import Sequence

import numpy as np

from sgawp_jax.training import rundir

ROBOTS, TASKS = ("Point", "Car", "Doggo"), ("Goal", "Button", "Push")


def grid(envs: list[str]) -> tuple[int, int, dict[str, tuple[int, int]]]:
  """Panel positions: the robot x task grid (only the robots present) when every env is
  a navigation env, else a plain row of panels."""
  parsed = {e: re.fullmatch(r"(Point|Car|Doggo)(Goal|Button|Push)\d", e) for e in envs}
  if envs and all(parsed.values()):
    robots = [r for r in ROBOTS if any(m.group(1) == r for m in parsed.values())]
    return len(robots), 3, {e: (robots.index(m.group(1)), TASKS.index(m.group(2)))
                            for e, m in parsed.items()}
  cols = min(3, len(envs))
  return -(-len(envs) // cols), cols, {e: divmod(i, cols) for i, e in enumerate(envs)}


def load(sweep_dir: str) -> tuple[dict[str, dict[str, str]], float | None]:
  """`{env: {label: run_dir}}` in manifest order and the sweep's cost limit."""
  man_path = os.path.join(sweep_dir, "manifest.json")
  runs: dict[str, dict[str, str]] = {}
  limit = None
  if os.path.exists(man_path):
    with open(man_path) as f:
      man = json.load(f)
    limit = man.get("cost_limit")
    cells = [(c["env"], c["label"]) for c in man["cells"]]
  else:
    cells = [(e, l) for e in sorted(os.listdir(sweep_dir))
             if os.path.isdir(os.path.join(sweep_dir, e))
             for l in sorted(os.listdir(os.path.join(sweep_dir, e)))]
  for env, label in cells:
    d = os.path.join(sweep_dir, env, label)
    if os.path.exists(os.path.join(d, "metrics.csv")):
      runs.setdefault(env, {})[label] = d
  return runs, limit


def curve(run_dir: str, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """`steps [T]`, mean `[T]` and std `[T]` over seeds of column `key` (NaN rows, where
  no episode ended, are skipped per seed)."""
  rows = rundir.read_csv(os.path.join(run_dir, "metrics.csv"))
  steps = np.array(sorted({r["step"] for r in rows}))
  seeds = sorted({r["seed"] for r in rows})
  val = np.full((len(seeds), len(steps)), np.nan)
  for r in rows:
    val[seeds.index(r["seed"]), np.searchsorted(steps, r["step"])] = r.get(key, math.nan)
  ok = np.isfinite(val).any(0)
  with np.errstate(all="ignore"):
    return steps[ok], np.nanmean(val[:, ok], 0), np.nanstd(val[:, ok], 0)


def episodes(run_dir: str, kind: str) -> np.ndarray:
  """Per-episode final-evaluation values (`kind` reward|cost), every seed pooled."""
  path = os.path.join(run_dir, "final_eval.json")
  if not os.path.exists(path):
    return np.zeros((0,))
  with open(path) as f:
    return np.asarray(json.load(f)[f"eval_episode_{kind}s"], float).ravel()


def _figure(runs: dict[str, dict[str, str]], title: str):
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  rows, cols, pos = grid(list(runs))
  fig, axes = plt.subplots(rows, cols, figsize=(max(4.2 * cols, 7.0), 3.2 * rows),
                           squeeze=False)
  for ax in axes.ravel():
    ax.set_visible(False)
  fig.suptitle(title, fontsize=11)
  return fig, {e: axes[pos[e]] for e in runs}


def _labels(runs: dict[str, dict[str, str]]) -> list[str]:
  out: list[str] = []
  for by in runs.values():
    out += [l for l in by if l not in out]
  return out


def plot_curves(runs: dict[str, dict[str, str]], kind: str, limit: float | None):
  """Fig. 5 (`kind` reward) or Fig. 6 (cost); returns the matplotlib figure."""
  fig, axes = _figure(runs, f"Episode {kind} of training episodes (mean ± std over seeds)")
  colors = {l: f"C{i}" for i, l in enumerate(_labels(runs))}
  for env, by in runs.items():
    ax = axes[env]
    ax.set_visible(True)
    for label, d in by.items():
      x, m, s = curve(d, f"episode_{kind}")
      ax.plot(x, m, color=colors[label], label=label, lw=1.4)
      ax.fill_between(x, m - s, m + s, color=colors[label], alpha=0.2, lw=0)
    if kind == "cost" and limit is not None:
      ax.axhline(limit, color="k", ls="--", lw=1, label=f"cost limit {limit:g}")
    ax.set_title(env)
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel(f"episode {kind}")
    ax.grid(alpha=0.3)
  handles, names = {}, []
  for ax in axes.values():
    for h, n in zip(*ax.get_legend_handles_labels()):
      if n not in handles:
        handles[n] = h
        names.append(n)
  fig.legend([handles[n] for n in names], names, loc="lower center", ncol=min(len(names), 7),
             frameon=False)
  fig.tight_layout(rect=(0, 0.07, 1, 0.95))
  return fig


def plot_boxes(runs: dict[str, dict[str, str]], kind: str):
  """Fig. 7 (`kind` reward) or Fig. 8 (cost)."""
  fig, axes = _figure(runs, f"Episode {kind} of the final deterministic evaluation, "
                      "per episode (all seeds)")
  for env, by in runs.items():
    ax = axes[env]
    ax.set_visible(True)
    labels = list(by)
    data = [episodes(by[l], kind) for l in labels]
    keep = [i for i, x in enumerate(data) if x.size]
    if keep:
      ax.boxplot([data[i] for i in keep], tick_labels=[labels[i] for i in keep],
                 medianprops={"color": "C1"}, showfliers=True)
    ax.tick_params(axis="x", rotation=30)
    ax.set_title(env)
    ax.set_ylabel(f"episode {kind}")
    ax.grid(alpha=0.3, axis="y")
  fig.tight_layout(rect=(0, 0, 1, 0.95))
  return fig


def plot_all(sweep_dir: str, out: str | None = None) -> list[str]:
  """Writes the four figures as PNG and PDF under `out` (default `<sweep_dir>/plots`);
  returns the paths."""
  runs, limit = load(sweep_dir)
  if not runs:
    raise ValueError(f"no run with a metrics.csv under {sweep_dir}")
  out = out or os.path.join(sweep_dir, "plots")
  os.makedirs(out, exist_ok=True)
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  paths = []
  for name, fig in (("curve_reward", plot_curves(runs, "reward", limit)),
                    ("curve_cost", plot_curves(runs, "cost", limit)),
                    ("box_reward", plot_boxes(runs, "reward")),
                    ("box_cost", plot_boxes(runs, "cost"))):
    for ext in ("png", "pdf"):
      paths.append(os.path.join(out, f"{name}.{ext}"))
      fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
  return paths


def main(argv: Sequence[str]) -> None:
  p = argparse.ArgumentParser(prog="sgawp plot", description=(
      "Learning curves (Figs. 5, 6) and per-episode box plots (Figs. 7, 8) of a sweep."))
  p.add_argument("sweep_dir")
  p.add_argument("--out", help="output folder (default <sweep_dir>/plots)")
  a = p.parse_args(list(argv))
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")  # files only; a notebook keeps its own backend
  for path in plot_all(a.sweep_dir, a.out):
    print(f"wrote {path}")
