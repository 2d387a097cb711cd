"""experiments/scene_fidelity.py's per-term breakdown of a trained policy (`--terms`): the
same episodes as the table's measurement, so its step cost equals the table's ESC."""

import os
import sys

import pytest

from sgawp_jax.cli import train as train_cli

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "experiments"))
import scene_fidelity  # pylint: disable=g-import-not-at-top,wrong-import-position

EPISODE = 60
ITER = 4 * EPISODE  # env steps per seed of one PPO iteration: 4 envs x EPISODE steps


@pytest.mark.slow
def test_terms_are_of_the_episodes_the_table_measures(tmp_path):
  out = str(tmp_path / "run")
  train_cli.train_main(["--algo", "ppo", "--env", "PointGoal1", "--seeds", "2",
                        "--num-envs", "4", "--stagger-groups", "1",
                        "--unroll-length", str(EPISODE),
                        "--episode-length", str(EPISODE), "--total-steps", str(2 * ITER),
                        "--log-every", str(ITER), "--eval-every", str(2 * ITER),
                        "--checkpoint-every", str(2 * ITER), "--eval-episodes", "2",
                        "--hidden", "8", "8", "--no-progress", "--no-tensorboard",
                        "--out", out])
  row = scene_fidelity.measure(out, 3)
  terms = scene_fidelity.cost_terms(out, 3)
  for scene, esc in (("default", row["esc_default"]), ("original", row["esc_original"])):
    t = terms[scene]
    assert t["cost"][0] == pytest.approx(esc, abs=1e-4)  # the same 2 x 3 episodes
    assert t["cost"][0] == t["cost"][1]  # a step cost is 0 or 1
    for k in ("cost/hazards", "cost/vases_contact", "cost/vases_velocity"):
      assert 0.0 <= t[k][1] <= EPISODE
      # Each constrained term is non-zero only on steps that cost.
      assert t[k][1] <= t["cost"][1] + 1e-6
  assert set(terms["default"]) == set(terms["original"])
  with_all_vases = scene_fidelity.cost_terms(out, 3, {"vase_slots": 0})
  assert set(with_all_vases["default"]) == set(terms["default"])
  with pytest.raises(ValueError, match="vase_slotz"):
    scene_fidelity.cost_terms(out, 3, {"vase_slotz": 0})
