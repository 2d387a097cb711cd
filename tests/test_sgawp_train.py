"""Trainer: CLI smoke, trace counts, determinism, resume equivalence, bad input."""

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax import train_cli
from sgawp_jax.config import make_config, preset
from sgawp_jax.testing import PointMassEnv
from sgawp_jax.train import Trainer, train

TINY = ["--env", "fake:PointMass", "--episode-length", "40", "--num-envs", "4",
        "--learning-starts", "64", "--log-every", "160", "--eval-every", "320",
        "--checkpoint-every", "320", "--eval-episodes", "2", "--buffer-capacity", "1000",
        "--hidden", "16", "16", "--batch-size", "32", "--threshold-k", "4", "--no-progress"]


def tiny_config(**kw):
  args = train_cli.TrainArgs(env="fake:PointMass", episode_length=40, num_envs=4,
                             learning_starts=64, log_every=160, eval_every=320,
                             checkpoint_every=320, eval_episodes=2, buffer_capacity=1000,
                             hidden=(16, 16), batch_size=32, threshold_k=4, progress=False)
  return train_cli.config_from_args(dataclasses.replace(args, **kw))


def test_cli_smoke_writes_config_metrics_checkpoints(tmp_path):
  out = str(tmp_path / "run")
  train_cli.train_main(TINY + ["--task-learner", "ddpg", "--safety-learner", "sac",
                               "--seeds", "2", "--total-steps", "640", "--out", out])
  cfg = json.load(open(os.path.join(out, "config.json")))
  assert cfg["name"] == "DDPG-SPSAC" and cfg["seeds"] == 2 and cfg["safety"]["conservative"]
  import csv
  rows = list(csv.DictReader(open(os.path.join(out, "metrics.csv"))))
  assert {r["seed"] for r in rows} == {"0", "1"}
  steps = sorted({int(r["step"]) for r in rows})
  assert steps[-1] >= 640 and len(rows) == 2 * len(steps)
  for col in ("episode_reward", "episode_cost", "eval_reward", "eval_cost", "threshold",
              "buffer_size", "task_critic_loss", "safety_critic_loss", "env_steps_per_s"):
    assert col in rows[0]
  last = [r for r in rows if int(r["step"]) == steps[-1]]
  assert all(math.isfinite(float(r["eval_reward"])) for r in last)
  assert all(math.isfinite(float(r["threshold"])) for r in last)  # K=4 episodes seen
  assert os.listdir(os.path.join(out, "checkpoints"))


def test_chunk_traces_env_step_once():
  env = PointMassEnv(40)
  tr = Trainer(env, tiny_config(total_steps=640))
  carry = tr.prefill(tr.init())
  carry, _ = tr.chunk(carry)
  n = env.trace_count
  carry, m = tr.chunk(carry)
  jax.block_until_ready(m)
  assert env.trace_count == n  # the second chunk reuses the compiled program
  assert tr.chunk._cache_size() == 1


def test_same_seed_same_metrics_and_resume_equals_uninterrupted(tmp_path):
  cfg = tiny_config(total_steps=960, seeds=2)
  drop = ("env_steps_per_s", "wall_s")
  key = lambda rows: [{k: v for k, v in r.items() if k not in drop} for r in rows]
  tr = Trainer(PointMassEnv(40), cfg)  # one compile serves the four runs
  full = train(cfg, trainer=tr, out_dir=str(tmp_path / "a"), progress=False)
  again = train(cfg, trainer=tr, out_dir=str(tmp_path / "b"), progress=False)
  np.testing.assert_equal(key(full), key(again))  # determinism
  # Interrupted: stop after the first checkpoint (step 352 per seed), then resume to the end.
  part = train(dataclasses.replace(cfg, total_steps=320), trainer=tr,
               out_dir=str(tmp_path / "c"), progress=False)
  rest = train(cfg, trainer=tr, out_dir=str(tmp_path / "c"), resume=True, progress=False)
  assert rest[0]["step"] > part[-1]["step"]
  np.testing.assert_equal(key(part + rest), key(full))
  import csv
  rows = list(csv.DictReader(open(tmp_path / "c" / "metrics.csv")))
  assert len(rows) == len(full)


def test_bad_input_raises():
  with pytest.raises(ValueError, match="unknown learner"):
    tiny_config(task_learner="ppo")
  with pytest.raises(ValueError, match="only 'sgawp'"):
    tiny_config(algo="cpo")
  with pytest.raises(ValueError, match="unknown combination"):
    preset("PPO-SPSAC")
  with pytest.raises(ValueError):
    tiny_config(num_envs=0)
  with pytest.raises(ValueError):
    tiny_config(buffer_capacity=4)
  with pytest.raises(ValueError, match="resume needs out_dir"):
    train(make_config(env="fake:PointMass"), resume=True)
  with pytest.raises(ValueError, match="unknown fake env"):
    train(make_config(env="fake:Nope"))


def test_named_combinations():
  assert {preset(n).name for n in ("SAC-SPSAC", "SAC-SPDDPG", "DDPG-SPSAC", "DDPG-SPDDPG")} == {
      "SAC-SPSAC", "SAC-SPDDPG", "DDPG-SPSAC", "DDPG-SPDDPG"}
  c = preset("DDPG-SPDDPG")
  assert c.safety.conservative and not c.task.conservative


@pytest.mark.slow
def test_real_env_smoke_and_resume(tmp_path):
  """Tiny SGAWP run on PointGoal1 (MJX, zero-size Data leaves): train, then resume."""
  from sgawp_jax.train import make_env
  cfg = dataclasses.replace(tiny_config(total_steps=704, seeds=2), env="PointGoal1")
  tr = Trainer(make_env("PointGoal1"), cfg)
  drop = ("env_steps_per_s", "wall_s")
  key = lambda rows: [{k: v for k, v in r.items() if k not in drop} for r in rows]
  full = train(cfg, trainer=tr, out_dir=str(tmp_path / "a"), progress=False)
  assert all(math.isfinite(r["eval_reward"]) for r in full[-2:])
  part = train(dataclasses.replace(cfg, total_steps=320), trainer=tr,
               out_dir=str(tmp_path / "b"), progress=False)
  rest = train(cfg, trainer=tr, out_dir=str(tmp_path / "b"), resume=True, progress=False)
  np.testing.assert_equal(key(part + rest), key(full))


def test_checkpoint_of_another_format_is_refused_clearly(tmp_path, monkeypatch):
  from sgawp_jax import checkpoint as ckpt
  carry = {"w": jnp.arange(3.0), "empty": jnp.zeros((0,))}
  monkeypatch.setattr(ckpt, "FORMAT_VERSION", ckpt.FORMAT_VERSION - 1)
  old = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  old.save(1, carry)
  old.close()
  monkeypatch.undo()
  new = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  with pytest.raises(ValueError, match="has format"):
    new.restore_latest(jax.eval_shape(lambda: carry))
  # Same format: restores, empty leaves included.
  same = ckpt.Checkpointer(str(tmp_path / "same"), max_to_keep=1, meta={})
  same.save(2, carry)
  got, step = same.restore_latest(jax.eval_shape(lambda: carry))
  assert step == 2 and got["empty"].shape == (0,)
  np.testing.assert_array_equal(got["w"], carry["w"])
