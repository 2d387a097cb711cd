"""Summary table, CSV and curves of issue 11's runs (`experiments/sgawp_ablation.py`).

    python experiments/sgawp_summary.py runs/i11/PointGoal1_* --out experiments/results/sgawp_ablation_PointGoal1 \
        [--until 512000]

Per run directory (`metrics.csv` with one row per seed and chunk): the last evaluation of
the safety and task policies (mean ± std over seeds, 20 deterministic episodes each), the
mean of each seed's last 3 evaluations, and the safety policy's training-episode average
over the whole run (the paper's "average episode reward / cost"). Writes `<out>.csv`
(eval curves, mean over seeds, against env steps and wall seconds), `<out>.md` (table)
and `<out>.png` (ER and ESC against env steps and wall time).
"""

from __future__ import annotations

import argparse
import csv
import math
import os

import numpy as np


def load(d: str, until: int | None = None) -> dict[int, list[dict[str, float]]]:
  """seed -> its metrics rows (floats, NaN where empty), rows past `until` dropped."""
  rows: dict[int, list[dict[str, float]]] = {}
  with open(os.path.join(d, "metrics.csv")) as f:
    for r in csv.DictReader(f):
      v = {k: (float(x) if x not in ("", None) else math.nan) for k, x in r.items()}
      if until is None or v["step"] <= until:
        rows.setdefault(int(v["seed"]), []).append(v)
  return rows


def evals(seed_rows: list[dict[str, float]], key: str) -> list[tuple[float, float, float]]:
  return [(r["step"], r["wall_s"], r[key]) for r in seed_rows if not math.isnan(r.get(key, math.nan))]


def pm(x: list[float]) -> str:
  return f"{np.mean(x):.2f} ± {np.std(x):.2f}"


def summarise(d: str, until: int | None = None) -> tuple[dict[str, str], list[list[float]]]:
  rows = load(d, until)
  seeds = sorted(rows)
  out = {"run": os.path.basename(d.rstrip("/")), "seeds": str(len(seeds))}
  for pre, label in (("eval", "safety"), ("task_eval", "task")):
    last = [evals(rows[s], f"{pre}_reward")[-1] for s in seeds]
    lastc = [evals(rows[s], f"{pre}_cost")[-1] for s in seeds]
    out["step"] = str(int(last[0][0]))
    out[f"{label} ER / ESC (last eval)"] = f"{pm([x[2] for x in last])} / {pm([x[2] for x in lastc])}"
    l3 = [np.mean([x[2] for x in evals(rows[s], f"{pre}_reward")[-3:]]) for s in seeds]
    l3c = [np.mean([x[2] for x in evals(rows[s], f"{pre}_cost")[-3:]]) for s in seeds]
    out[f"{label} ER / ESC (last 3 evals)"] = f"{pm(l3)} / {pm(l3c)}"
  tr = [np.nanmean([r["episode_reward"] for r in rows[s]]) for s in seeds]
  tc = [np.nanmean([r["episode_cost"] for r in rows[s]]) for s in seeds]
  out["safety training-episode average ER / EC"] = f"{pm(tr)} / {pm(tc)}"
  lam = [rows[s][-1].get("lagrange_multiplier", math.nan) for s in seeds]
  out["lambda (last row)"] = "-" if np.all(np.isnan(lam)) else f"{np.nanmean(lam):.2f}"
  out["wall_s"] = f"{rows[seeds[0]][-1]['wall_s']:.0f}"
  curve = []
  n = min(len(evals(rows[s], "eval_reward")) for s in seeds)
  for i in range(n):
    pts = {k: [evals(rows[s], k)[i] for s in seeds]
           for k in ("eval_reward", "eval_cost", "task_eval_reward", "task_eval_cost")}
    curve.append([pts["eval_reward"][0][0], pts["eval_reward"][0][1]] +
                 [float(np.mean([p[2] for p in pts[k]])) for k in pts])
  return out, curve


def main() -> None:
  p = argparse.ArgumentParser()
  p.add_argument("runs", nargs="+")
  p.add_argument("--out", required=True)
  p.add_argument("--until", type=int, default=None,
                 help="summarise each run as it stood at this env step (runs of different "
                      "lengths compared at one budget)")
  a = p.parse_args()
  table, curves = [], {}
  for d in a.runs:
    if not os.path.exists(os.path.join(d, "metrics.csv")):
      continue
    s, c = summarise(d, a.until)
    table.append(s)
    curves[s["run"]] = c
  cols = list(table[0])
  with open(a.out + ".md", "w") as f:
    f.write("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n")
    for s in table:
      f.write("| " + " | ".join(s[c] for c in cols) + " |\n")
  with open(a.out + ".csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["run", "step", "wall_s", "safety_ER", "safety_ESC", "task_ER", "task_ESC"])
    for name, c in curves.items():
      for r in c:
        w.writerow([name] + [f"{x:.4g}" for x in r])
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  fig, ax = plt.subplots(2, 2, figsize=(11, 7))
  for name, c in curves.items():
    c = np.asarray(c)
    for j, (col, lab) in enumerate(((2, "safety ER"), (3, "safety ESC"))):
      ax[j, 0].plot(c[:, 0], c[:, col], marker="o", label=name)
      ax[j, 1].plot(c[:, 1], c[:, col], marker="o", label=name)
      ax[j, 0].set_ylabel(lab)
  ax[1, 0].axhline(25, color="k", ls=":")
  ax[1, 1].axhline(25, color="k", ls=":")
  ax[1, 0].set_xlabel("env steps per seed")
  ax[1, 1].set_xlabel("wall seconds (seeds vmapped, shared 2-core CPU)")
  ax[0, 0].legend(fontsize=7)
  fig.suptitle("SGAWP safety policy, deterministic eval (20 episodes, mean over seeds)")
  fig.tight_layout()
  fig.savefig(a.out + ".png", dpi=80)
  print(open(a.out + ".md").read())


if __name__ == "__main__":
  main()
