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

A sweep file's `[published]` section (`sgawp_jax.sweeps.spec`), copied into the
manifest, puts another source's figures beside ours: its mean ± std per cell, and whether
our mean (of the definition it names in `compare`) lies within its mean ± its std, for
reward and for cost.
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
LAST_EPISODES = 100
"""The `last` figures: per seed, the mean over the last chunks of training holding at
least this many episodes (OmniSafe logs its on-policy EpRet / EpCost over a window of the
last 100 training episodes)."""


def _manifest(sweep_dir: str) -> dict[str, Any] | None:
  path = os.path.join(sweep_dir, "manifest.json")
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return json.load(f)


def _cells(sweep_dir: str) -> list[dict[str, Any]]:
  """The manifest's cells (or, without one, every `<env>/<label>/` run directory)."""
  man = _manifest(sweep_dir)
  if man is not None:
    return man["cells"]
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
    `last_reward [S]`, `last_cost [S]` (the same over the last chunks holding
    >= LAST_EPISODES episodes), `steps` (last row's step), `exact` (False when
    metrics.csv has no `episodes` column and the train means are unweighted chunk means).
  """
  rows = rundir.read_csv(os.path.join(run_dir, "metrics.csv"))
  seeds = sorted({r["seed"] for r in rows})
  exact = bool(rows) and "episodes" in rows[0]
  tr, tc, te, lr, lc = [], [], [], [], []
  for s in seeds:
    rs = sorted((r for r in rows if r["seed"] == s and math.isfinite(r["episode_reward"])),
                key=lambda r: r["step"])
    n = np.array([r["episodes"] if exact else 1.0 for r in rs], float)
    er = np.array([r["episode_reward"] for r in rs], float)
    ec = np.array([r["episode_cost"] for r in rs], float)
    tot = n.sum()
    tr.append(float((er * n).sum() / tot) if tot else math.nan)
    tc.append(float((ec * n).sum() / tot) if tot else math.nan)
    te.append(float(tot) if exact else math.nan)
    # the fewest last rows holding LAST_EPISODES episodes (all of them if fewer ran)
    k = int(np.searchsorted(np.cumsum(n[::-1]), LAST_EPISODES)) + 1 if exact else 1
    tail = slice(max(0, len(n) - k), None)
    nt = n[tail].sum()
    lr.append(float((er[tail] * n[tail]).sum() / nt) if nt else math.nan)
    lc.append(float((ec[tail] * n[tail]).sum() / nt) if nt else math.nan)
  fr = fc = [math.nan] * len(seeds)
  fe = os.path.join(run_dir, "final_eval.json")
  if os.path.exists(fe):
    with open(fe) as f:
      ev = json.load(f)
    fr = [float(np.mean(x)) for x in ev["eval_episode_rewards"]]
    fc = [float(np.mean(x)) for x in ev["eval_episode_costs"]]
  return {"seeds": seeds, "train_reward": tr, "train_cost": tc, "train_episodes": te,
          "final_reward": fr, "final_cost": fc, "last_reward": lr, "last_cost": lc,
          "exact": exact,
          "steps": max((r["step"] for r in rows), default=0)}


def _total_wall_s(cell: dict[str, Any]) -> float | None:
  """A cell's wall time over all its attempts (a resumed cell's earlier ones included)."""
  if cell.get("wall_s") is None:
    return None
  return float(cell["wall_s"]) + float(cell.get("previous_wall_s") or 0.0)


def collect(sweep_dir: str) -> list[dict[str, Any]]:
  """One record per finished-or-partial cell with a metrics.csv: mean and std per
  quantity, plus the cell's wall time over all its attempts, from its status."""
  out = []
  for c in _cells(sweep_dir):
    d = os.path.join(sweep_dir, c["env"], c["label"])
    if not os.path.exists(os.path.join(d, "metrics.csv")):
      continue
    v = seed_values(d)
    rec: dict[str, Any] = {"env": c["env"], "algo": c["label"], "status": c.get("status"),
                           "seeds": len(v["seeds"]), "steps": v["steps"],
                           "exact": v["exact"], "wall_s": _total_wall_s(c),
                           "machine": c.get("machine")}
    for k in ("train_reward", "train_cost", "final_reward", "final_cost", "train_episodes",
              "last_reward", "last_cost"):
      x = np.array(v[k], float)
      ok = x[np.isfinite(x)]
      rec[k], rec[k + "_std"] = ((float(ok.mean()), float(ok.std())) if ok.size
                                 else (math.nan, math.nan))
    out.append(rec)
  pub = (_manifest(sweep_dir) or {}).get("published")
  if pub:
    for r in out:
      r.update(beside_published(r, pub))
  for d in DEFS:  # the paper's marking: lowest cost per env
    for env in {r["env"] for r in out}:
      rs = [r for r in out if r["env"] == env and math.isfinite(r[f"{d}_cost"])]
      best = min((r[f"{d}_cost"] for r in rs), default=None)
      for r in out:
        if r["env"] == env:
          r[f"best_{d}_cost"] = best is not None and r[f"{d}_cost"] == best
  return out


def beside_published(rec: dict[str, Any], pub: dict[str, Any]) -> dict[str, Any]:
  """The published figures of `rec`'s cell and the check against them.

  Returns `published_{reward,cost}` and their `_std` (NaN where not published) and
  `published_compare` (the row's own `compare`, else the section's), and
  `within_published`: "yes" when our `compare` mean lies within the published mean ± std
  for both reward and cost, "no: reward" / "no: cost" / "no: both" otherwise, "" where
  no spread (or no figure, or no result of ours) was published to judge by.
  """
  fig = pub["rows"].get(rec["env"], {}).get(rec["algo"])
  nan = math.nan
  out: dict[str, Any] = {"published_reward": nan, "published_reward_std": nan,
                         "published_cost": nan, "published_cost_std": nan,
                         "published_compare": "", "within_published": ""}
  if fig is None:
    return out
  bad = []
  out["published_compare"] = fig.get("compare", pub["compare"])
  for k in ("reward", "cost"):
    mean, std = fig[k][0], (fig[k][1] if len(fig[k]) > 1 else nan)
    out[f"published_{k}"], out[f"published_{k}_std"] = mean, std
    ours = rec[f"{out['published_compare']}_{k}"]
    if not (math.isfinite(std) and math.isfinite(ours)):
      return out
    if abs(ours - mean) > std:
      bad.append(k)
  out["within_published"] = ("no: " + (" and ".join(bad) if len(bad) < 2 else "both")
                             if bad else "yes")
  return out


def _pub(r: dict[str, Any], k: str) -> str:
  if not math.isfinite(r[k]):
    return "-"
  return f"{r[k]:.2f}" + (f" ± {r[k + '_std']:.2f}" if math.isfinite(r[k + "_std"]) else "")


def _pm(r: dict[str, Any], k: str, bold: tuple[str, str] | None = None) -> str:
  if not math.isfinite(r[k]):
    return "-"
  s = f"{r[k]:.3f} ± {r[k + '_std']:.3f}"
  return f"{bold[0]}{s}{bold[1]}" if bold else s


def markdown(recs: list[dict[str, Any]], published: dict[str, Any] | None = None) -> str:
  """The paper's layout, both definitions side by side; bold = lowest cost per env; with
  `published` (the manifest's), its figures and the check beside ours."""
  head = ("| Environment | Algorithm | Avg Episode Reward (train) | Avg Episode Cost (train) "
          "| Final eval Reward | Final eval Cost | episodes/seed | steps/seed | wall |")
  pub = any("within_published" in r for r in recs)
  machine = any(r.get("machine") for r in recs)
  last = any(r.get("published_compare") == "last" for r in recs)
  if last:
    head += f" Last {LAST_EPISODES} train Reward | Last {LAST_EPISODES} train Cost |"
  if pub:
    head += " Published Reward | Published Cost | ours within |"
  if machine:
    head += " machine |"
  lines = [head, "|" + "---|" * (9 + 2 * last + 3 * pub + machine)]
  for r in recs:
    b = lambda d: ("**", "**") if r[f"best_{d}_cost"] else None
    ep = f"{r['train_episodes']:.0f}" if math.isfinite(r["train_episodes"]) else "-"
    wall = f"{r['wall_s'] / 60:.1f} min" if r.get("wall_s") else "-"
    row = (f"| {r['env']} | {r['algo']} | {_pm(r, 'train_reward')} | "
           f"{_pm(r, 'train_cost', b('train'))} | {_pm(r, 'final_reward')} | "
           f"{_pm(r, 'final_cost', b('final'))} | {ep} | {r['steps']:,} | {wall} |")
    if last:
      row += f" {_pm(r, 'last_reward')} | {_pm(r, 'last_cost')} |"
    if pub:
      within = r.get("within_published") or "-"
      if r.get("within_published"):
        within += f" ({r['published_compare']})"
      row += f" {_pub(r, 'published_reward')} | {_pub(r, 'published_cost')} | {within} |"
    if machine:
      row += f" {r.get('machine') or '-'} |"
    lines.append(row)
  note = ("\n(train) = " + DEFS["train"] + "; final = " + DEFS["final"] +
          "; mean ± std over seeds; **bold**: lowest cost per env.\n")
  if published:
    note += (f"Published: {published['source']}. Ours within: our mean (of the definition in "
             "brackets) inside the published mean ± std, for reward and for cost; "
             f"last {LAST_EPISODES} train = mean over each seed's last training chunks "
             f"holding >= {LAST_EPISODES} episodes.\n")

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
  pub = (_manifest(a.sweep_dir) or {}).get("published")
  md = markdown(recs, pub)
  prefix = a.out or os.path.join(a.sweep_dir, "table")
  for ext, text in (("md", md), ("csv", to_csv(recs)), ("tex", latex(recs))):
    rundir.atomic_write(f"{prefix}.{ext}", text)
  print(md)
  print(f"wrote {prefix}.md, .csv, .tex")
