"""Sweep files: config resolution, the shipped files' grids and limits, load errors,
published figures, shards, --dry-run and its time estimates (no training).
"""

from __future__ import annotations

import dataclasses
import json
import os

import pytest

from sgawp_jax.sweeps import estimate
from sgawp_jax.sweeps import spec as sw
from sgawp_jax.sweeps import runner as sweep_run
from sgawp_jax.sweeps import stored
from sgawp_jax.sgawp.config import SGAWPConfig
import sweep_helpers

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_override_nested_dotted_and_types():
  cfg = sw.override(SGAWPConfig(), {"curiosity.enabled": False, "task.hidden": [8, 8],
                                    "task.actor_lr": 1, "num_envs": 2})
  assert cfg.curiosity.enabled is False and cfg.task.hidden == (8, 8)
  assert cfg.task.actor_lr == 1.0 and isinstance(cfg.task.actor_lr, float)
  assert cfg.num_envs == 2 and cfg.safety == SGAWPConfig().safety  # nothing else moved
  with pytest.raises(ValueError, match=r"CuriosityConfig has no field 'enabld'.*enabled"):
    sw.override(SGAWPConfig(), {"curiosity.enabld": False})
  with pytest.raises(ValueError, match=r"config.num_envs: expected int"):
    sw.override(SGAWPConfig(), {"num_envs": True})
  with pytest.raises(ValueError, match="is a section"):
    sw.override(SGAWPConfig(), {"curiosity": 1})


def test_shipped_files_resolve_with_the_papers_grid():
  for name, n in (("main", 9 * 6), ("ablation_exploration", 3 * 2),
                  ("ablation_combinations", 9 * 4)):
    s = sw.load(os.path.join(REPO, "experiments", f"{name}.toml"))
    assert {"cpu", "paper"} <= set(s.budgets), name
    cells = sw.cells(s)
    assert len(cells) == n and all(c.run.seeds == 3 for c in cells)
    assert all(c.run.total_steps >= 300_000 for c in cells)
    assert all(c.run.total_steps >= 8_000_000 for c in sw.cells(s, budget="paper"))
  main = sw.load(os.path.join(REPO, "experiments", "main.toml"))
  sg = sw.cells(main, envs=["PointGoal2"], algos=["sgawp-DDPG-SPDDPG"])[0]
  assert sg.config.name == "DDPG-SPDDPG" and sg.config.safety.conservative
  ppo = sw.cells(main, envs=["PointGoal2"], algos=["ppo"])[0]
  assert ppo.run.total_steps == 304_000  # rounded up to whole 16,000-step rollouts
  abl = sw.load(os.path.join(REPO, "experiments", "ablation_exploration.toml"))
  off = [c for c in sw.cells(abl) if c.algo.label.endswith("nocuriosity")]
  assert off and not any(c.config.curiosity.enabled for c in off)


def test_load_errors_name_the_problem(tmp_path):
  bad = {
      "unknown section": ("[sweeps]\nname='x'\n", r"unknown section"),
      "algo key": ("[sweep]\nenvs=['fake:PointMass']\n[[algo]]\nname='ppo'\nlr=1\n",
                   r"unknown key\(s\) \['lr'\]"),
      "bad config": ("[sweep]\nenvs=['fake:PointMass']\n[[algo]]\nlabel='p'\nname='ppo'\n"
                     "config={clipp=1}\n", r"algo 'p' config: PPOConfig has no field 'clipp'"),
      "combo": ("[sweep]\nenvs=['e']\n[[algo]]\nname='sac'\ncombo='SAC-SPSAC'\n",
                "--combo applies to an algorithm with named configs"),
      "duplicate": ("[sweep]\nenvs=['e']\n[[algo]]\nname='sac'\n[[algo]]\nname='sac'\n",
                    "duplicate algo labels"),
  }
  base = "[sweep]\nenvs=['e']\n[[algo]]\nlabel='p'\nname='ppo'\n[published]\n"
  bad.update({
      "no source": (base + "e.p={reward=[1.0], cost=[2.0]}\n", "needs a `source`"),
      "published env": (base + "source='s'\nf.p={reward=[1.0], cost=[2.0]}\n",
                        "'f' is not one of the sweep's envs"),
      "published label": (base + "source='s'\ne.q={reward=[1.0], cost=[2.0]}\n",
                          "not an algo label"),
      "published figure": (base + "source='s'\ne.p={reward=[1.0, -1.0], cost=[2.0]}\n",
                           r"must be \[mean\] or \[mean, std\]"),
      "published compare": (base + "source='s'\ne.p={reward=[1.0], cost=[2.0], "
                            "compare='best'}\n", "compare 'best' must be one of"),
  })
  for what, (text, msg) in bad.items():
    path = sweep_helpers.write_file(str(tmp_path), text, f"{what.replace(' ', '_')}.toml")
    with pytest.raises(ValueError, match=msg):
      sw.load(path)


def test_reference_file_carries_the_published_figures_into_the_manifest(tmp_path):
  ref = sw.load(os.path.join(REPO, "experiments", "reference.toml"))
  rows = ref.published["rows"]
  assert ref.published["compare"] == "last" and "OmniSafe" in ref.published["source"]
  assert rows["PointGoal1"]["ppo-lag"] == {"reward": [12.96, 6.95], "cost": [25.80, 34.99]}
  assert rows["PointGoal1"]["sac-lag"]["compare"] == "final"
  # every cell of the grid has a published row, and the manifest carries them to `table`
  assert {c.key for c in sw.cells(ref)} == {f"{e}/{a}" for e in rows for a in rows[e]}
  man = sweep_run.write_manifest(str(tmp_path), ref, sw.cells(ref))
  assert man["published"] == ref.published


def test_shards_are_disjoint_and_cover_the_grid():
  s = sw.load(os.path.join(REPO, "experiments", "ablation_combinations.toml"))
  full = sw.cells(s)
  parts = [sw.shard(full, f"{i}/4") for i in range(4)]
  keys = [c.key for p in parts for c in p]
  assert sorted(keys) == sorted(c.key for c in full) and len(set(keys)) == len(keys)
  # A filter keeps grid indices, so filtered shards still agree with the full split.
  sub = sw.shard(sw.cells(s, envs=["CarGoal2"]), "1/4")
  assert {c.key for c in sub} <= {c.key for c in parts[1]}
  with pytest.raises(ValueError, match="need 0 <= i < n"):
    sw.shard(full, "4/4")
  with pytest.raises(ValueError, match="must be i/n"):
    sw.shard(full, "1-4")


def test_dry_run_lists_cells_and_estimate(capsys, tmp_path):
  sweep_run.main([os.path.join(REPO, "experiments", "main.toml"), "--dry-run", "--envs",
                  "PointGoal2,CarGoal2", "--algos", "sgawp-DDPG-SPDDPG,ppo",
                  "--out", str(tmp_path)])
  out = capsys.readouterr().out
  assert "CarGoal2/ppo" in out and "PointGoal2/sgawp-DDPG-SPDDPG" in out
  assert "304,000" in out and "estimated wall time" in out
  assert not os.listdir(tmp_path)  # a dry run writes nothing


def test_dry_run_names_done_cells_whose_env_was_not_recorded(capsys, tmp_path):
  """A finished run written before config.json recorded the env's fingerprint cannot be
  compared with today's env: the dry run says so instead of a plain `done`."""
  s = sw.load(os.path.join(REPO, "experiments", "main.toml"))
  cells = sw.cells(s, envs=["PointGoal2"], algos=["ppo", "trpo"])
  now = stored.env_fingerprint(cells[0].run.env, cells[0].run.scene)
  for c, env in zip(cells, (None, now)):
    d = stored.cell_dir(str(tmp_path), c)
    os.makedirs(d)
    with open(os.path.join(d, "config.json"), "w") as f:
      json.dump(dict(stored.cell_meta(c), **({"env": env} if env else {})), f)
    stored.write_status(d, status="done")
  assert [stored.env_unrecorded(c, stored.cell_dir(str(tmp_path), c)) for c in cells] == [
      True, False]
  sweep_run.main([os.path.join(REPO, "experiments", "main.toml"), "--dry-run", "--envs",
                  "PointGoal2", "--algos", "ppo,trpo", "--out", str(tmp_path)])
  lines = capsys.readouterr().out.splitlines()
  assert lines[2].endswith("done, env unrecorded") and lines[3].endswith(" done")
  assert "0.0 min" in lines[4]  # both count as finished
  assert lines[5].startswith("1 done cell(s) record no env fingerprint")


def test_sgawp_unread_fields_follow_its_switches():
  base = SGAWPConfig()
  shield = tuple(f"shield.{f.name}" for f in dataclasses.fields(base.shield)
                 if f.name != "enabled")
  assert base.unread() == ("cost_window", "lagrange") + shield + ("budget_penalty",)
  lag = dataclasses.replace(base, safety_lagrangian=True)
  assert lag.unread() == shield + ("budget_penalty",)
  budget = dataclasses.replace(base, budget_in_state=True)
  names = [f.name for f in dataclasses.fields(base.lagrange)]
  assert names[:3] == ["cost_limit", "init", "lr"]
  assert budget.unread() == (("cost_window",) + tuple(f"lagrange.{n}" for n in names[1:])
                             + shield)
  assert "lagrange.cost_limit" not in budget.unread()


def test_method_ablation_file_reproduces_the_earlier_presets_and_the_sweep_limit():
  """experiments/ablation_method.toml: each entry labelled with an earlier preset's name is
  that preset exactly; the sweep's one cost limit reaches every cell."""
  from sgawp_jax.sgawp import presets
  s = sw.load(os.path.join(REPO, "experiments", "ablation_method.toml"))
  cells = {c.algo.label: c for c in sw.cells(s)}
  named = [k for k in cells if k in presets.HIDDEN_PRESETS or k in presets.PRESETS]
  assert sorted(named) == sorted(["guided-lagrangian", "paper", "safe", "guided", "guided-ar10",
                                  "guided-ar10-utd16-gate"])
  for k in named:
    assert cells[k].config == presets.preset(k), k
  assert cells["lagrange-init-0"].config == presets.preset("guided-ar10-utd16-gate-slowlam")
  assert all(c.config.lagrange.cost_limit == s.cost_limit == 20.0 for c in cells.values())
  assert cells["no-gate"].config == dataclasses.replace(
      presets.preset("guided-lagrangian"), safety=dataclasses.replace(
          presets.preset("guided-lagrangian").safety, guide_gate=False))


def test_sweep_cost_limit_is_the_one_limit(tmp_path):
  p = tmp_path / "s.toml"
  p.write_text('[sweep]\nenvs = ["fake:PointMass"]\ncost_limit = 10.0\n'
               '[[algo]]\nname = "ppo-lag"\n')
  s = sw.load(str(p))
  assert sw.cells(s)[0].config.lagrange.cost_limit == 10.0
  p.write_text('[sweep]\nenvs = ["fake:PointMass"]\ncost_limit = 10.0\n'
               '[[algo]]\nname = "ppo-lag"\nconfig = { "lagrange.cost_limit" = 25.0 }\n')
  with pytest.raises(ValueError, match="algo 'ppo-lag': lagrange.cost_limit 25.0 differs"):
    sw.load(str(p))
  p.write_text('[sweep]\nenvs = ["fake:PointMass"]\n[[algo]]\nname = "ppo"\npreset = "paper"\n')
  with pytest.raises(ValueError, match="algo 'ppo': --preset applies to an algorithm with named"):
    sw.load(str(p))


def test_heldout_file_judges_the_method_unchanged_on_untuned_envs_and_seeds():
  """experiments/heldout.toml: no tuning env (PointGoal1/2) or tuning seed (0-5); the
  improved method is the preset itself; one multiplier limit for every algorithm."""
  from sgawp_jax.sgawp import presets
  s = sw.load(os.path.join(REPO, "experiments", "heldout.toml"))
  cells = sw.cells(s)
  assert not {"PointGoal1", "PointGoal2"} & {c.env for c in cells}
  assert all(c.run.seed >= 6 and c.run.seeds == 3 and c.run.total_steps >= 1_000_000
             for c in cells)
  assert s.final_eval_episodes >= 100
  gl = [c for c in cells if c.algo.label == "guided-lagrangian"]
  assert len(gl) == 3 and all(c.config == presets.preset("guided-lagrangian") for c in gl)
  assert all(c.config.lagrange.cost_limit == 20.0 for c in cells)


def test_estimates_time_each_algorithm_like_its_family():
  s = sw.load(os.path.join(REPO, "experiments", "heldout.toml"))
  est = {c.algo.label: estimate.estimate_s(c) for c in sw.cells(s, envs=["PointButton2"])}
  assert est["cpo"] == pytest.approx(est["trpo-lag"])  # CPO steps like TRPO
  assert est["ppo-lag"] < est["guided-lagrangian"] < est["sac-lag"]


def test_estimates_slow_the_env_bound_families_by_robot_not_the_learner_bound_ones():
  s = sw.load(os.path.join(REPO, "experiments", "main.toml"))
  est = {(c.env, c.algo.label): estimate.estimate_s(c) - estimate.COMPILE_S[c.algo.name.split("-")[0]]
         for c in sw.cells(s, envs=["PointGoal2", "CarGoal2", "DoggoGoal2"])}
  assert est[("CarGoal2", "ppo")] == pytest.approx(2 * est[("PointGoal2", "ppo")])
  sg = next(label for _, label in est if label.startswith("sgawp"))
  assert est[("CarGoal2", sg)] == pytest.approx(est[("PointGoal2", sg)] / 0.95)
  assert est[("DoggoGoal2", sg)] == pytest.approx(est[("PointGoal2", sg)] / 0.95)
  # SAC pays Car's and Doggo's extra env time per env step on top of its Point rate.
  steps = 3 * 300_000
  assert est[("CarGoal2", "sac")] == pytest.approx(est[("PointGoal2", "sac")] + steps * 3.3e-4)
  assert est[("DoggoGoal2", "sac")] == pytest.approx(est[("PointGoal2", "sac")] + steps * 3.2e-4)
  assert est[("PointGoal2", "sac")] == pytest.approx(steps / estimate.RATES["sac"])
  # One update per env step (SAC-Lag's recipe) is the line's second point: main's
  # PointGoal2 SAC-Lag cell, whose chunks took 4,553 s.
  assert est[("PointGoal2", "sac-lag")] == pytest.approx(4553.0)
