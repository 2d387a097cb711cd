"""Tables (both definitions, exact count-weighted averages, best marking, md/csv/tex), the
figures (files, grid), and the ablation notebook executed against the tiny sweep."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from sgawp_jax.analysis import plots
from sgawp_jax.analysis import tables
import sweep_helpers

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(d: str, rows: list[tuple[int, int, float, float, float]], final: list[list[float]],
         counts: bool = True) -> None:
  """A run directory by hand: rows (step, seed, episode_reward, episode_cost, episodes)."""
  os.makedirs(d, exist_ok=True)
  with open(os.path.join(d, "metrics.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["step", "seed", "episode_reward", "episode_cost"] + (["episodes"] if counts else []))
    for r in rows:
      w.writerow([r[0], r[1], "" if np.isnan(r[2]) else r[2], "" if np.isnan(r[3]) else r[3]]
                 + ([r[4]] if counts else []))
  with open(os.path.join(d, "final_eval.json"), "w") as f:
    json.dump({"eval_episode_rewards": final, "eval_episode_costs": [[2 * x for x in s]
                                                                     for s in final]}, f)


@pytest.fixture(name="sweep")
def _sweep(tmp_path):
  nan = float("nan")
  # Seed 0: 1 episode of reward 1 then 3 of reward 5 -> exact mean 4 (unweighted: 3).
  _run(str(tmp_path / "PointGoal2" / "a"),
       [(10, 0, 1.0, 10.0, 1), (20, 0, 5.0, 2.0, 3), (10, 1, 2.0, 4.0, 2), (20, 1, nan, nan, 0)],
       [[1.0, 3.0], [5.0, 7.0]])
  _run(str(tmp_path / "PointGoal2" / "b"),
       [(10, 0, 0.0, 1.0, 1), (10, 1, 0.0, 3.0, 1)], [[0.0, 0.0], [1.0, 1.0]])
  _run(str(tmp_path / "CarPush2" / "a"), [(10, 0, 1.0, 1.0, 1)], [[0.0]], counts=False)
  return str(tmp_path)


def test_both_definitions_exact_and_marked(sweep):
  recs = {(r["env"], r["algo"]): r for r in tables.collect(sweep)}
  a = recs[("PointGoal2", "a")]
  # train: per seed 4.0 (weighted) and 2.0, then mean/std over seeds.
  assert a["train_reward"] == pytest.approx(3.0) and a["train_reward_std"] == pytest.approx(1.0)
  assert a["train_cost"] == pytest.approx(((10 + 3 * 2) / 4 + 4) / 2)
  assert a["train_episodes"] == pytest.approx(3.0) and a["exact"]
  assert a["final_reward"] == pytest.approx(4.0) and a["final_cost"] == pytest.approx(8.0)
  b = recs[("PointGoal2", "b")]
  assert b["best_train_cost"] and not a["best_train_cost"]  # lowest cost per env
  assert b["best_final_cost"] and not a["best_final_cost"]
  assert not recs[("CarPush2", "a")]["exact"]


def test_outputs_in_three_formats(sweep):
  tables.main([sweep])
  md = open(os.path.join(sweep, "table.md")).read()
  assert "| PointGoal2 | b |" in md and "**2.000 ± 1.000**" in md
  assert "mean over all training episodes (paper)" in md
  assert "unweighted chunk means" in md  # the CarPush2 run has no episode counts
  tex = open(os.path.join(sweep, "table.tex")).read()
  assert r"\mathbf{2.000 \pm 1.000}" in tex and r"\begin{tabular}" in tex
  rows = list(csv.DictReader(open(os.path.join(sweep, "table.csv"))))
  assert len(rows) == 3 and {"train_cost", "final_cost_std", "best_train_cost"} <= set(rows[0])


def test_last_training_episodes_are_the_fewest_last_chunks_holding_the_window(tmp_path, monkeypatch):
  monkeypatch.setattr(tables, "LAST_EPISODES", 4)
  # seed 0: chunks of 2, 3 and 2 episodes: the last two chunks (5 >= 4) -> (3*4 + 2*6) / 5;
  # seed 1 ran 3 episodes in all (< 4): all of them -> 2.
  d = str(tmp_path / "run")
  _run(d, [(10, 0, 0.0, 0.0, 2), (20, 0, 4.0, 1.0, 3), (30, 0, 6.0, 2.0, 2),
           (10, 1, 2.0, 1.0, 1), (20, 1, 2.0, 1.0, 2)], [[0.0], [0.0]])
  v = tables.seed_values(d)
  assert v["last_reward"] == pytest.approx([24 / 5, 2.0])
  assert v["last_cost"] == pytest.approx([7 / 5, 1.0])


def test_published_figures_beside_ours_and_the_spread_check(sweep):
  man = {"cells": [{"env": "PointGoal2", "label": "a", "status": "done", "machine": "2 CPUs"},
                   {"env": "PointGoal2", "label": "b", "status": "done"}],
         "published": {"source": "Someone 2024", "compare": "final", "rows": {"PointGoal2": {
             # ours final: a 4.0 / 8.0; b 0.5 / 1.0
             "a": {"reward": [3.5, 0.5], "cost": [9.0, 1.0]},
             "b": {"reward": [0.0, 0.4], "cost": [1.0], "compare": "train"}}}}}
  with open(os.path.join(sweep, "manifest.json"), "w") as f:
    json.dump(man, f)
  recs = {r["algo"]: r for r in tables.collect(sweep)}
  a, b = recs["a"], recs["b"]
  assert a["within_published"] == "yes" and a["published_cost_std"] == 1.0
  assert b["published_compare"] == "train" and b["within_published"] == ""  # no cost spread
  man["published"]["rows"]["PointGoal2"]["a"]["reward"] = [3.0, 0.5]
  man["published"]["rows"]["PointGoal2"]["a"]["cost"] = [9.0, 0.5]
  assert tables.beside_published(a, man["published"])["within_published"] == "no: both"
  man["published"]["rows"]["PointGoal2"]["a"]["cost"] = [9.0, 1.0]
  assert tables.beside_published(a, man["published"])["within_published"] == "no: reward"
  tables.main([sweep])
  md = open(os.path.join(sweep, "table.md")).read()
  assert "| 3.50 ± 0.50 | 9.00 ± 1.00 | yes (final) | 2 CPUs |" in md
  assert "Published: Someone 2024." in md


def test_figures_written_on_the_robot_task_grid(sweep, tmp_path):
  rows, cols, pos = plots.grid(["PointGoal2", "CarPush2", "PointButton2"])
  assert (rows, cols) == (2, 3) and pos["CarPush2"] == (1, 2) and pos["PointButton2"] == (0, 1)
  assert plots.grid(["fake:PointMass"])[:2] == (1, 1)
  x, m, s = plots.curve(os.path.join(sweep, "PointGoal2", "a"), "episode_reward")
  assert list(x) == [10, 20] and m == pytest.approx([1.5, 5.0]) and s == pytest.approx([0.5, 0])
  paths = plots.plot_all(sweep, str(tmp_path / "figs"))
  names = {os.path.basename(p) for p in paths}
  assert names == {f"{k}.{e}" for k in ("curve_reward", "curve_cost", "box_reward", "box_cost")
                   for e in ("png", "pdf")}
  assert all(os.path.getsize(p) > 1000 for p in paths)


@pytest.mark.slow  # a kernel, and a PointGoal1 training compile (~3.5 min of the suite)
def test_notebook_executes_on_the_tiny_sweep(tmp_path_factory, monkeypatch):
  nbformat = pytest.importorskip("nbformat")
  nbclient = pytest.importorskip("nbclient")
  tiny = sweep_helpers.tiny_sweep(tmp_path_factory)
  monkeypatch.setenv("SGAWP_SWEEP", tiny["out"])
  monkeypatch.setenv("SGAWP_SWEEP_EXTRA", "")
  monkeypatch.setenv("SGAWP_REPO", REPO)
  nb = nbformat.read(os.path.join(REPO, "experiments", "notebooks", "ablations.ipynb"), 4)
  nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                          resources={"metadata": {"path": str(tmp_path_factory.mktemp("nb"))}}
                          ).execute()
  text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
  assert "tiny: 2 of 4 cells done" in text
  assert "trained PointGoal1 to step 1024: eval ER" in text  # the `train(...)` cell ran
  assert "fake:PointMass: curiosity changes reward by" in text
