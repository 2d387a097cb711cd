"""The sweep runner: locks, failures recorded, finished cells skipped, interrupted ones
resumed, changed cells re-run, identical cells reused, attempts' wall times (the sweep
files themselves: test_sweep_files.py).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from sgawp_jax.analysis import tables
from sgawp_jax.training import rundir
from sgawp_jax.sweeps import spec as sw
from sgawp_jax.sweeps import runner as sweep_run
from sgawp_jax.sweeps import stored
import sweep_helpers

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

@pytest.fixture(name="tiny")
def _tiny(tmp_path_factory):
  return sweep_helpers.tiny_sweep(tmp_path_factory)


# ---- locks (no training) ------------------------------------------------------------------


def test_lock_excludes_and_stale_locks_are_taken_over(tmp_path):
  d = str(tmp_path / "env" / "cell")
  assert sweep_run.acquire(d)
  assert not sweep_run.acquire(d)  # this (live) process holds it
  dead = subprocess.Popen([sys.executable, "-c", "pass"])
  dead.wait()
  with open(d + ".lock", "w") as f:  # a crashed process's lock on this host
    json.dump({"host": os.uname().nodename, "pid": dead.pid, "time": 0}, f)
  assert sweep_run.acquire(d)
  sweep_run.release(d)
  assert not os.path.exists(d + ".lock")


# ---- the tiny sweep (trained once) ---------------------------------------------------------


def test_sweep_runs_records_failures_and_writes_results(tiny):
  man = json.load(open(os.path.join(tiny["out"], "manifest.json")))
  st = {c["cell"]: c for c in man["cells"]}
  assert st["fake:Nope/sgawp-DDPG-SPDDPG"]["status"] == "failed"
  assert "unknown fake env" in st["fake:Nope/sgawp-DDPG-SPDDPG"]["error"]
  for label in ("sgawp-DDPG-SPDDPG", "sgawp-DDPG-SPDDPG-nocuriosity"):
    c = st[f"fake:PointMass/{label}"]
    assert c["status"] == "done" and c["wall_s"] > 0, c
    d = os.path.join(tiny["out"], "fake:PointMass", label)
    meta = json.load(open(os.path.join(d, "config.json")))
    assert meta["config"]["curiosity"]["enabled"] == (not label.endswith("nocuriosity"))
    rows = rundir.read_csv(os.path.join(d, "metrics.csv"))
    assert {r["seed"] for r in rows} == {0, 1} and max(r["step"] for r in rows) == 1024
    assert sum(r["episodes"] for r in rows) > 0
    ev = json.load(open(os.path.join(d, "final_eval.json")))
    assert len(ev["eval_episode_costs"]) == 2 and len(ev["eval_episode_costs"][0]) == 3
    assert os.path.isdir(os.path.join(d, "checkpoints"))


def test_rerun_skips_done_and_failed_cells(tiny, capsys):
  assert tiny["exit_code"] == 1  # cells failed: the first run exited non-zero, after all ran
  with pytest.raises(SystemExit) as e:
    sweep_run.main([tiny["file"], "--out", tiny["out"]])
  assert e.value.code == 1
  cap = capsys.readouterr()
  assert cap.out.count("skipped, done") == 2 and "failed earlier" in cap.out
  assert "2 cell(s) failed: fake:Nope/sgawp-DDPG-SPDDPG" in cap.err


def test_interrupted_cell_resumes_from_its_checkpoint(tiny, tmp_path, capsys):
  out = str(tmp_path / "tiny")
  label = "sgawp-DDPG-SPDDPG-nocuriosity"
  src = os.path.join(tiny["out"], "fake:PointMass", label)
  d = os.path.join(out, "fake:PointMass", label)
  shutil.copytree(src, d)
  want = rundir.read_csv(os.path.join(d, "metrics.csv"))
  # As a kill after the 768-step checkpoint leaves it: rows past it, no final files.
  shutil.rmtree(os.path.join(d, "checkpoints", "1024"))
  os.remove(os.path.join(d, "final_eval.json"))
  started = time.strftime(stored.TIME_FORMAT, time.localtime(time.time() - 3600))
  with open(d + ".status.json", "w") as f:
    json.dump({"status": "running", "started": started}, f)
  sweep_run.main([tiny["file"], "--out", out, "--envs", "fake:PointMass", "--algos", label,
                  "--no-reuse"])
  st = sweep_run.read_status(d)
  assert st["status"] == "done" and st["resumed"] is True, st
  # The killed attempt's time counts, to its last metrics row.
  assert st["previous_wall_s"] == pytest.approx(want[-1]["wall_s"]) and want[-1]["wall_s"] > 0
  got = rundir.read_csv(os.path.join(d, "metrics.csv"))
  assert [r["step"] for r in got] == [r["step"] for r in want]
  # Resumed from 768 steps, the last rows equal the uninterrupted run's.
  for k in ("train_cost_rate", "buffer_size", "threshold"):
    assert [r[k] for r in got] == pytest.approx([r[k] for r in want], rel=1e-5), k


def test_a_cell_whose_config_changed_is_not_taken_as_done(tiny, tmp_path, capsys):
  """A finished cell whose stored config differs from what the file now gives it (e.g. a
  preset changed since it ran) is skipped with the differing keys named, not reported
  done; `--rerun-changed` trains it again from scratch, not from its checkpoints."""
  out = str(tmp_path / "tiny")
  label = "sgawp-DDPG-SPDDPG"
  src = os.path.join(tiny["out"], "fake:PointMass", label)
  d = os.path.join(out, "fake:PointMass", label)
  shutil.copytree(src, d)
  shutil.copy(src + ".status.json", d + ".status.json")
  args = [tiny["file"], "--out", out, "--envs", "fake:PointMass", "--algos", label,
          "--no-reuse"]
  sweep_run.main(args)
  assert "skipped, done" in capsys.readouterr().out  # unchanged: done
  with open(os.path.join(d, "config.json")) as f:
    meta = json.load(f)
  meta["config"]["updates_per_iter"] = 3  # as if it ran under another preset
  with open(os.path.join(d, "config.json"), "w") as f:
    json.dump(meta, f)
  sweep_run.main(args + ["--dry-run"])
  assert capsys.readouterr().out.splitlines()[2].endswith("changed")
  sweep_run.main(args)
  cap = capsys.readouterr().out
  assert "configs changed since it ran (config.updates_per_iter)" in cap and "--rerun-changed" in cap
  assert json.load(open(os.path.join(d, "config.json")))["config"]["updates_per_iter"] == 3
  sweep_run.main(args + ["--rerun-changed"])
  st = sweep_run.read_status(d)
  assert st["status"] == "done" and st["resumed"] is False, st
  cell, = sw.cells(sw.load(tiny["file"]), envs=["fake:PointMass"], algos=[label])
  assert sweep_run.changed_keys(cell, d) == []


def test_a_difference_no_config_reads_does_not_make_a_cell_changed(tiny, tmp_path):
  """`paper` has no multiplier: the sweep's cost limit in its `lagrange` section decides
  nothing, so a run stored under another limit is still this cell's. Once either side
  learns a multiplier, the same difference counts."""
  label = "sgawp-DDPG-SPDDPG"
  d = str(tmp_path / "cell")
  os.makedirs(d)
  with open(os.path.join(tiny["out"], "fake:PointMass", label, "config.json")) as f:
    meta = json.load(f)
  cell, = sw.cells(sw.load(tiny["file"]), envs=["fake:PointMass"], algos=[label])

  def stored(**config):
    m = json.loads(json.dumps(meta))
    for k, v in config.items():
      section, _, name = k.partition(".")
      if name:
        m["config"][section][name] = v
      else:
        m["config"][section] = v
    with open(os.path.join(d, "config.json"), "w") as f:
      json.dump(m, f)

  stored(**{"lagrange.cost_limit": 20.0, "lagrange.lr": 1e-3, "cost_window": 4})
  assert sweep_run.changed_keys(cell, d) == []
  lag_cell = dataclasses.replace(
      cell, config=dataclasses.replace(cell.config, safety_lagrangian=True))
  assert sweep_run.changed_keys(lag_cell, d) == [
      "config.cost_window", "config.lagrange.cost_limit", "config.lagrange.lr",
      "config.safety_lagrangian"]
  stored(**{"lagrange.cost_limit": 20.0, "safety_lagrangian": True})
  assert sweep_run.changed_keys(cell, d) == ["config.lagrange.cost_limit",
                                             "config.safety_lagrangian"]
  assert sweep_run.changed_keys(lag_cell, d) == ["config.lagrange.cost_limit"]


def test_identical_cell_in_a_sibling_sweep_is_copied(tiny, capsys):
  text = sweep_helpers.TINY.replace('name = "tiny"', 'name = "tiny2"').replace(
      '"fake:Nope", ', "")
  path = sweep_helpers.write_file(os.path.dirname(tiny["file"]), text, "tiny2.toml")
  out = os.path.join(os.path.dirname(tiny["out"]), "tiny2")
  sweep_run.main([path, "--out", out, "--algos", "sgawp-DDPG-SPDDPG"])
  assert "(copied from tiny/fake:PointMass/sgawp-DDPG-SPDDPG)" in capsys.readouterr().out
  st = sweep_run.read_status(os.path.join(out, "fake:PointMass", "sgawp-DDPG-SPDDPG"))
  src = sweep_run.read_status(os.path.join(tiny["out"], "fake:PointMass", "sgawp-DDPG-SPDDPG"))
  assert st["status"] == "done"
  assert st["copied_from"] == os.path.join("tiny", "fake:PointMass", "sgawp-DDPG-SPDDPG")
  assert (st["code"], st["started"], st["wall_s"]) == (src["code"], src["started"], src["wall_s"])


def test_jobs_run_cells_in_worker_processes(tiny, tmp_path):
  """--jobs 2: each cell in its own process with its own log; the failing fake:Nope
  cells are cheap (they fail at make_env), so this times the process path, not training."""
  out = str(tmp_path / "tiny")
  shutil.copytree(tiny["out"], out)
  with pytest.raises(SystemExit):  # the fake:Nope cells fail again
    sweep_run.main([tiny["file"], "--out", out, "--envs", "fake:Nope", "--retry-failed",
                    "--jobs", "2"])
  logs = sorted(os.listdir(os.path.join(out, "logs")))
  assert logs == ["fake:Nope__sgawp-DDPG-SPDDPG-nocuriosity.log",
                  "fake:Nope__sgawp-DDPG-SPDDPG.log"]
  man = json.load(open(os.path.join(out, "manifest.json")))
  st = {c["cell"]: c for c in man["cells"]}
  assert st["fake:Nope/sgawp-DDPG-SPDDPG-nocuriosity"]["status"] == "failed"
  assert st["fake:PointMass/sgawp-DDPG-SPDDPG"]["status"] == "done"  # untouched
  ran = sweep_run.read_status(os.path.join(out, "fake:Nope", "sgawp-DDPG-SPDDPG"))
  before = sweep_run.read_status(os.path.join(tiny["out"], "fake:Nope", "sgawp-DDPG-SPDDPG"))
  # Retried by a worker, not left as copied (a timestamp alone has 1 s resolution).
  assert ran["attempt"] == before["attempt"] + 1 and ran["status"] == "failed", (
      ran, {n: open(os.path.join(out, "logs", n)).read()[-2000:] for n in logs})
  assert ran["error"].startswith("ValueError") or "Unknown" in ran["error"], ran["error"]


def test_a_worker_that_dies_unrecorded_is_marked_failed(tiny, tmp_path):
  """A worker killed (or crashed) before it records its cell leaves the old status; the
  parent records the cell as failed with the log's end, so manifest and exit code say so."""
  cell = next(c for c in sw.cells(sw.load(tiny["file"])) if c.env == "fake:PointMass")
  d = str(tmp_path / "fake:PointMass" / cell.algo.label)
  log = tmp_path / "worker.log"
  log.write_text("compiling\nKilled\n")
  sweep_run.write_status(d, status="done", attempt=3, wall_s=1.0)
  sweep_run._record_dead_worker(cell, d, 0, 3, str(log))  # exit 0: nothing to record
  assert sweep_run.read_status(d)["status"] == "done"
  sweep_run._record_dead_worker(cell, d, -9, 3, str(log))  # never started the cell
  st = sweep_run.read_status(d)
  assert (st["status"], st["attempt"], st["traceback"]) == ("failed", 4, ["compiling", "Killed"])
  assert "exited with code -9" in st["error"] and st["cell"] == cell.key
  sweep_run.write_status(d, status="running", attempt=5)  # killed mid-run
  sweep_run._record_dead_worker(cell, d, -9, 4, str(log))
  assert sweep_run.read_status(d)["status"] == "failed"
  sweep_run.write_status(d, status="failed", attempt=6, error="ValueError: x")  # recorded
  sweep_run._record_dead_worker(cell, d, 1, 5, str(log))
  assert sweep_run.read_status(d)["error"] == "ValueError: x"


def test_watchdog_ends_a_stalled_process():
  code = ("import time; from sgawp_jax.sweeps.runner import Watchdog\n"
          "w = Watchdog(0.4, lambda idle: print('stalled', flush=True))\n"
          "for _ in range(3): time.sleep(0.2); w.beat()\n"  # beats keep it alive
          "print('alive', flush=True); time.sleep(30)\n")
  p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                     cwd=REPO)
  assert p.returncode == 3 and p.stdout.split() == ["alive", "stalled"], (p.stdout, p.stderr)


def test_trained_policy_reloads_for_rendering(tiny):
  import numpy as np  # pylint: disable=g-import-not-at-top
  from sgawp_jax.analysis import render  # pylint: disable=g-import-not-at-top
  d = os.path.join(tiny["out"], "fake:PointMass", "sgawp-DDPG-SPDDPG")
  act, meta = render.policy_act(d, seed=1)
  a = np.asarray(act(np.zeros(6, np.float32)))
  assert a.shape == (2,) and np.all(np.abs(a) <= 1) and meta["seed"] == 1
  assert meta["step"] == 1024 and meta["name"] == "DDPG-SPDDPG"
  with pytest.raises(ValueError, match=r"seed 5 is not in .*\[0, 1\]"):
    render.policy_act(d, seed=5)


def test_a_cell_run_before_a_config_field_existed_is_still_reused(tiny):
  # A sibling run whose config.json predates the `shield` field (and the learners'
  # `cost_gamma`): their defaults are the old behaviour, so it is the same cell.
  src = os.path.join(tiny["out"], "fake:PointMass", "sgawp-DDPG-SPDDPG")
  root = os.path.dirname(tiny["out"])
  old = os.path.join(root, "old", "fake:PointMass", "sgawp-DDPG-SPDDPG")
  shutil.copytree(src, old)
  shutil.copy(src + ".status.json", old + ".status.json")
  with open(os.path.join(old, "config.json")) as f:
    meta = json.load(f)
  del meta["config"]["shield"]
  for learner in ("task", "safety"):
    del meta["config"][learner]["cost_gamma"]
  with open(os.path.join(old, "config.json"), "w") as f:
    json.dump(meta, f)
  text = sweep_helpers.TINY.replace('name = "tiny"', 'name = "tiny3"').replace(
      '"fake:Nope", ', "")
  path = sweep_helpers.write_file(os.path.dirname(tiny["file"]), text, "tiny3.toml")
  out = os.path.join(root, "tiny3")
  try:
    sweep_run.main([path, "--out", out, "--algos", "sgawp-DDPG-SPDDPG"])
  finally:  # other tests of the module look for siblings of `tiny` too
    shutil.rmtree(os.path.join(root, "old"))
  st = sweep_run.read_status(os.path.join(out, "fake:PointMass", "sgawp-DDPG-SPDDPG"))
  assert st["status"] == "done"
  assert st["copied_from"] == os.path.join("old", "fake:PointMass", "sgawp-DDPG-SPDDPG")


def test_a_killed_attempt_counts_its_wall_time_to_its_last_metrics_row(tmp_path):
  d = str(tmp_path)
  with open(os.path.join(d, "metrics.csv"), "w") as f:
    f.write("step,seed,wall_s\n0,0,5.0\n0,1,5.0\n100,0,42.5\n100,1,42.5\n")
  at = lambda dt: time.strftime(stored.TIME_FORMAT, time.localtime(time.time() + dt))
  assert stored.attempt_wall_s(d, {"status": "running", "started": at(-60)}) == 42.5
  assert stored.attempt_wall_s(d, {"status": "failed", "wall_s": 7.0}) == 7.0
  # Started after the file's last write: the attempt wrote no row of its own.
  assert stored.attempt_wall_s(d, {"status": "running", "started": at(3600)}) == 0.0
  assert stored.attempt_wall_s(d, {"status": "running"}) == 0.0
  assert stored.attempt_wall_s(str(tmp_path / "none"), {"started": at(-60)}) == 0.0


def test_tables_give_a_resumed_cell_the_wall_time_of_all_its_attempts():
  assert tables._total_wall_s({"wall_s": 60.0, "previous_wall_s": 30.0}) == 90.0
  assert tables._total_wall_s({"wall_s": 60.0}) == 60.0
  assert tables._total_wall_s({"status": "pending"}) is None
