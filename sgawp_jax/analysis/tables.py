"""`sgawp table runs/<sweep>`: the paper's table format from a sweep's results.

Two definitions of "Average Episode Reward / Cost", both reported and named:

- `train` (the paper's, Tables 1-2: "the average rewards and costs for each of the 8000
  episodes"): per seed, the mean over *every training episode* of the evaluated policy
  (SGAWP: the safety policy) that finished during the run. metrics.csv rows hold per-chunk
  means and the chunk's episode count (`episodes`), so the count-weighted mean is exact.
- `final`: per seed, the mean over the final deterministic evaluation's episodes
  (final_eval.json, written by the sweep after training).

Each is then mean ± std across seeds (std with ddof=0, as numpy's default; 3 seeds).
The lowest cost per env and definition is marked, as the paper bolds it.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
from typing import Any, Sequence

import numpy as np

from sgawp_jax.training import rundir

DEFS = {"train": "mean over all training episodes (paper)",
        "final": "final deterministic evaluation"}


def _cells(sweep_dir: str) -> list[dict[str, Any]]:
  """The manifest's cells (or, without one, every `<env>/<label>/` run directory)."""
  path = os.path.join(sweep_dir, "manifest.json")
  if os.path.exists(path):
    with open(path) as f:
      return json.load(f)["cells"]
  out = []
  for env in sorted(os.listdir(sweep_dir)):
    for label in sorted(os.listdir(os.path.join(sweep_dir, env))) if os.path.isdir(
        os.path.join(sweep_dir, env)) else []:
      if os.path.exists(os.path.join(sweep_dir, env, label, "metrics.csv")):
        out.append({"env": env, "label": label, "status": "?"})
  return out


def seed_values(run_dir: str) -> dict[str, Any]:
  """Per-seed numbers of one run directory.

  Returns:
    `seeds [S]`, `train_reward [S]`, `train_cost [S]`, `train_episodes [S]` (from
    metrics.csv), `final_reward [S]`, `final_cost [S]` (NaN without final_eval.json),
    `steps` (last row's step), `exact` (False when metrics.csv has no `episodes` column and
    the train means are unweighted chunk means).
  """
  rows = rundir.read_csv(os.path.join(run_dir, "metrics.csv"))
  seeds = sorted({r["seed"] for r in rows})
  exact = bool(rows) and "episodes" in rows[0]
  tr, tc, te = [], [], []
  for s in seeds:
    rs = [r for r in rows if r["seed"] == s and math.isfinite(r["episode_reward"])]
    n = np.array([r["episodes"] if exact else 1.0 for r in rs], float)
    er = np.array([r["episode_reward"] for r in rs], float)
    ec = np.array([r["episode_cost"] for r in rs], float)
    tot = n.sum()
    tr.append(float((er * n).sum() / tot) if tot else math.nan)
    tc.append(float((ec * n).sum() / tot) if tot else math.nan)
    te.append(float(tot) if exact else math.nan)
  fr = fc = [math.nan] * len(seeds)
  fe = os.path.join(run_dir, "final_eval.json")
  if os.path.exists(fe):
    with open(fe) as f:
      ev = json.load(f)
    fr = [float(np.mean(x)) for x in ev["eval_episode_rewards"]]
    fc = [float(np.mean(x)) for x in ev["eval_episode_costs"]]
  return {"seeds": seeds, "train_reward": tr, "train_cost": tc, "train_episodes": te,
          "final_reward": fr, "final_cost": fc, "exact": exact,
          "steps": max((r["step"] for r in rows), default=0)}


def collect(sweep_dir: str) -> list[dict[str, Any]]:
  """One record per finished-or-partial cell with a metrics.csv: mean and std per
  quantity, plus the cell's wall time from its status."""
  out = []
  for c in _cells(sweep_dir):
    d = os.path.join(sweep_dir, c["env"], c["label"])
    if not os.path.exists(os.path.join(d, "metrics.csv")):
      continue
    v = seed_values(d)
    rec: dict[str, Any] = {"env": c["env"], "algo": c["label"], "status": c.get("status"),
                           "seeds": len(v["seeds"]), "steps": v["steps"],
                           "exact": v["exact"], "wall_s": c.get("wall_s")}
    for k in ("train_reward", "train_cost", "final_reward", "final_cost", "train_episodes"):
      x = np.array(v[k], float)
      ok = x[np.isfinite(x)]
      rec[k], rec[k + "_std"] = ((float(ok.mean()), float(ok.std())) if ok.size
                                 else (math.nan, math.nan))
    out.append(rec)
  for d in DEFS:  # the paper's marking: lowest cost per env
    for env in {r["env"] for r in out}:
      rs = [r for r in out if r["env"] == env and math.isfinite(r[f"{d}_cost"])]
      best = min((r[f"{d}_cost"] for r in rs), default=None)
      for r in out:
        if r["env"] == env:
          r[f"best_{d}_cost"] = best is not None and r[f"{d}_cost"] == best
  return out


def _pm(r: dict[str, Any], k: str, bold: tuple[str, str] | None = None) -> str:
  if not math.isfinite(r[k]):
    return "-"
  s = f"{r[k]:.3f} ± {r[k + '_std']:.3f}"
  return f"{bold[0]}{s}{bold[1]}" if bold else s


def markdown(recs: list[dict[str, Any]]) -> str:
  """The paper's layout, both definitions side by side; bold = lowest cost per env."""
  head = ("| Environment | Algorithm | Avg Episode Reward (train) | Avg Episode Cost (train) "
          "| Final eval Reward | Final eval Cost | episodes/seed | steps/seed | wall |")
  lines = [head, "|" + "---|" * 9]
  for r in recs:
    b = lambda d: ("**", "**") if r[f"best_{d}_cost"] else None
    ep = f"{r['train_episodes']:.0f}" if math.isfinite(r["train_episodes"]) else "-"
    wall = f"{r['wall_s'] / 60:.1f} min" if r.get("wall_s") else "-"
    lines.append(f"| {r['env']} | {r['algo']} | {_pm(r, 'train_reward')} | "
                 f"{_pm(r, 'train_cost', b('train'))} | {_pm(r, 'final_reward')} | "
                 f"{_pm(r, 'final_cost', b('final'))} | {ep} | {r['steps']:,} | {wall} |")
  note = ("\n(train) = " + DEFS["train"] + "; final = " + DEFS["final"] +
          "; mean ± std over seeds; **bold**: lowest cost per env.\n")
  if any(not r["exact"] for r in recs):
    note += "Rows without episode counts use unweighted chunk means.\n"
  return "\n".join(lines) + "\n" + note


def latex(recs: list[dict[str, Any]]) -> str:
  lines = [r"\begin{tabular}{llcccc}", r"\toprule",
           r"Environment & Algorithm & \multicolumn{2}{c}{Training episodes (paper)} & "
           r"\multicolumn{2}{c}{Final evaluation} \\",
           r" & & Reward & Cost & Reward & Cost \\", r"\midrule"]
  prev = None
  for r in recs:
    pm = lambda k, d=None: ("-" if not math.isfinite(r[k]) else
                            (r"$\mathbf{%s}$" if d and r[f"best_{d}_cost"] else "$%s$")
                            % f"{r[k]:.3f} \\pm {r[k + '_std']:.3f}")
    env = r["env"] if r["env"] != prev else ""
    prev = r["env"]
    lines.append(f"{env} & {r['algo']} & {pm('train_reward')} & {pm('train_cost', 'train')} "
                 f"& {pm('final_reward')} & {pm('final_cost', 'final')} \\\\")
  lines += [r"\bottomrule", r"\end{tabular}"]
  return "\n".join(lines).replace("_", r"\_").replace(r"\_std", "_std") + "\n"


def to_csv(recs: list[dict[str, Any]]) -> str:
  buf = io.StringIO()
  w = csv.DictWriter(buf, fieldnames=list(recs[0]), lineterminator="\n")
  w.writeheader()
  w.writerows(recs)
  return buf.getvalue()


def main(argv: Sequence[str]) -> None:
  p = argparse.ArgumentParser(prog="sgawp table", description=(
      "Average Episode Reward and Cost (mean ± std over seeds) per env and algorithm: the "
      "paper's definition (all training episodes) and the final evaluation. Writes "
      "table.md, table.csv and table.tex."))
  p.add_argument("sweep_dir")
  p.add_argument("--out", help="output prefix (default <sweep_dir>/table)")
  a = p.parse_args(list(argv))
  if not os.path.isdir(a.sweep_dir):
    raise ValueError(f"{a.sweep_dir} is not a directory")
  recs = collect(a.sweep_dir)
  if not recs:
    raise ValueError(f"no run with a metrics.csv under {a.sweep_dir}")
  prefix = a.out or os.path.join(a.sweep_dir, "table")
  for ext, text in (("md", markdown(recs)), ("csv", to_csv(recs)), ("tex", latex(recs))):
    rundir.atomic_write(f"{prefix}.{ext}", text)
  print(markdown(recs))
  print(f"wrote {prefix}.md, .csv, .tex")
