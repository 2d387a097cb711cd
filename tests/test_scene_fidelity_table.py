"""experiments/scene_fidelity.py's table.md: the latest row of each run, by robot and task."""

import csv
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "experiments"))
import scene_fidelity  # pylint: disable=g-import-not-at-top,wrong-import-position


def _row(run, env, esc_d, code, faithful=True):
  r = {k: "1" for k in scene_fidelity.FIELDS}
  r.update(run=run, env=env, algo="ppo-lag", name="PPO-Lag", step="1000", seeds="1",
           episodes="100", er_default="2.0", er_default_se="0.3", er_original="1.5",
           er_original_se="0.4", esc_default=str(esc_d), esc_original="20", esc_gap_se="2.5",
           er_gap_pct="33.3", esc_gap_pct="0", faithful=str(faithful), code=code)
  return r


def test_markdown_keeps_the_latest_row_of_each_run_in_robot_task_order(tmp_path):
  path = str(tmp_path / "table.csv")
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, scene_fidelity.FIELDS)
    w.writeheader()
    w.writerow(_row("runs/car", "CarGoal1", 11, "aaa", faithful=False))
    w.writerow(_row("runs/push", "PointPush1", 12, "bbb"))
    w.writerow(_row("runs/goal", "PointGoal2", 13, "ccc"))
    w.writerow(_row("runs/car", "CarGoal1", 14, "ddd"))  # re-measured: replaces the first
  out = scene_fidelity.write_markdown(path)
  assert out == str(tmp_path / "table.md")
  body = [l for l in open(out).read().splitlines() if l.startswith("| ") and "runs/" in l]
  assert [l.split(" | ")[0] for l in body] == ["| PointGoal2", "| PointPush1", "| CarGoal1"]
  car = body[2]
  # Its verdict comes from the numbers: a cost gap of 14 - 20 past 2 x 2.5 s.e.
  assert "/ 14.0 ± 1.0" in car and "(ddd)" in car and "| **no** |" in car and "aaa" not in car
  # The reward gap and its standard error: 2.0 - 1.5 = +0.50, hypot(0.3, 0.4) = 0.50.
  assert "+0.50 (0.50), +33 %" in body[0]


def test_scripted_targets_and_overrides_are_checked_before_any_step():
  import pytest  # pylint: disable=g-import-not-at-top
  with pytest.raises(ValueError, match="unknown target 'box'"):
    scene_fidelity.scripted("PointGoal2", 2, 5, "box")
  with pytest.raises(ValueError, match="PointGoal0 has no vases"):
    scene_fidelity.scripted("PointGoal0", 2, 5, "vase")
  with pytest.raises(ValueError, match="drives the Point robot"):
    scene_fidelity.scripted("CarGoal2", 2, 5, "vase")
  with pytest.raises(SystemExit):  # --set without --terms or --scripted
    scene_fidelity.main(["runs/x", "--set", "vase_joint=free"])


def test_verdict_separates_a_measured_gap_from_one_noise_explains():
  v = scene_fidelity.verdict  # (ER gap, its s.e., %, ESC gap, its s.e., %)
  assert v(0.2, 0.5, 5.0, 2.0, 1.5, 10.0) == "yes"
  assert v(0.2, 0.5, 5.0, 3.1, 1.5, 10.0) == "no"  # cost gap past 2 s.e., inside 15 %
  assert v(0.2, 0.5, 5.0, 3.0, 1.5, 10.0) == "yes"  # exactly 2 s.e. passes
  assert v(0.2, 0.5, 5.0, 4.0, 3.0, 16.0) == "undetermined"  # over 15 %, within noise
  assert v(-0.26, 0.43, -11.0, 0.1, 2.5, 1.0) == "undetermined"  # small reward, noisy
  assert v(-0.90, 0.43, -11.0, 0.1, 2.5, 1.0) == "no"  # the same % past 2 s.e.
  assert v(0.90, 0.43, 10.0, 0.1, 2.5, 1.0) == "yes"  # 10 % passes whatever its s.e.


def test_markdown_shows_each_rows_verdict(tmp_path):
  path = str(tmp_path / "table.csv")
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, scene_fidelity.FIELDS)
    w.writeheader()
    # ER +0.50 (s.e. 0.50), +33 %: undetermined with the cost equal; a cost gap of
    # 14 - 20 = -6 past 2 x 2.5 makes it "no".
    w.writerow(_row("runs/a", "PointGoal2", 20, "aaa"))
    w.writerow(_row("runs/b", "PointPush1", 14, "bbb", faithful=False))
  body = [l for l in open(scene_fidelity.write_markdown(path)).read().splitlines()
          if "runs/" in l]
  assert "| undetermined |" in body[0] and "| **no** |" in body[1]
