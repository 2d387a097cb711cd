"""The generic training loop and run directories, driven by SGAWP on the fake env:
CLI smoke, the step grid, traces, determinism, resume (also after kill -9), refusals."""

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.training import registry as algos
from sgawp_jax.training import loop
from sgawp_jax.training import progress
from sgawp_jax.training import rundir
from sgawp_jax.cli import train as train_cli
from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.training.config import RunConfig
from sgawp_jax.sgawp.config import SGAWPConfig, ThresholdConfig
from envs.fake import PointMassEnv

TINY = ["--env", "fake:PointMass", "--episode-length", "40", "--num-envs", "4",
        "--learning-starts", "64", "--log-every", "160", "--eval-every", "320",
        "--checkpoint-every", "320", "--eval-episodes", "2", "--buffer.capacity", "1000",
        "--task.hidden", "16", "16", "--safety.hidden", "16", "16", "--task.batch-size", "32",
        "--safety.batch-size", "32", "--threshold.k-episodes", "4", "--no-progress"]
NOISE = ("env_steps_per_s", "wall_s")


def tiny(**run_kw):
  cfg = SGAWPConfig(num_envs=4, learning_starts=64,
                    task=LearnerConfig(algo="sac", hidden=(16, 16), batch_size=32),
                    safety=LearnerConfig(algo="ddpg", hidden=(16, 16), batch_size=32,
                                         conservative=True),
                    buffer=BufferConfig(capacity=1000), threshold=ThresholdConfig(k_episodes=4))
  run = RunConfig(env="fake:PointMass", episode_length=40, log_every=160, eval_every=320,
                  checkpoint_every=320, eval_episodes=2, total_steps=640, seeds=2)
  return dataclasses.replace(run, **run_kw), cfg


@pytest.fixture(scope="module")
def trainer():
  """One compiled SGAWP program (2 seeds) shared by the tests of this module."""
  run, cfg = tiny()
  from sgawp_jax.sgawp.agent import SGAWP
  env = PointMassEnv(40)
  return loop.Trainer(SGAWP(env, cfg, episode_length=40, eval_episodes=2), run), cfg


def strip(rows):
  return [{k: v for k, v in r.items() if k not in NOISE} for r in rows]


def read(path):
  with open(path, newline="") as f:
    return list(csv.DictReader(f))


def test_cli_smoke_writes_run_directory(tmp_path):
  out = str(tmp_path / "run")
  train_cli.train_main(TINY + ["--task.algo", "ddpg", "--safety.algo", "sac", "--seeds", "2",
                               "--total-steps", "600", "--out", out])
  meta = json.load(open(os.path.join(out, "config.json")))
  assert meta["name"] == "DDPG-SPSAC" and meta["run"]["seeds"] == 2
  assert meta["config"]["safety"]["conservative"]
  rows = read(os.path.join(out, "metrics.csv"))
  # The regular grid: multiples of log_every (warm-up of 64 counted), ending at 600 exactly.
  assert [int(r["step"]) for r in rows[::2]] == [160, 320, 480, 600]
  assert {r["seed"] for r in rows} == {"0", "1"}
  for r in rows:
    is_eval = int(r["step"]) in (320, 600)
    for col in ("eval_reward", "eval_cost", "task_eval_reward", "task_eval_cost"):
      assert (r[col] != "") == is_eval, (r["step"], col)
    assert 0.0 <= float(r["train_cost_rate"]) <= 1.0
    assert 0.0 <= float(r["safety_kept_frac"]) <= 1.0
    # Every transition is kept until K=4 safety episodes of 40 steps have ended (step 320):
    # then the threshold is finite and the filter starts dropping.
    size, step = float(r["buffer_size"]), int(r["step"])
    assert size == step if step <= 320 else step // 2 < size <= step
  assert math.isfinite(float(rows[-1]["threshold"]))
  assert sorted(os.listdir(os.path.join(out, "tb"))) == ["seed_0", "seed_1"]
  assert any(n.startswith("events") for n in os.listdir(os.path.join(out, "tb", "seed_0")))
  assert sorted(int(n) for n in os.listdir(os.path.join(out, "checkpoints"))
                if n.isdigit()) == [320, 600]
  timing = json.load(open(os.path.join(out, "timing.json")))
  assert timing["compile_s"] > 0 and timing["total_s"] >= timing["chunks_s"]


def test_chunks_of_any_length_reuse_one_program(trainer):
  tr, cfg = trainer
  env = tr.alg.raw_env
  run, _ = tiny(total_steps=600)
  loop.train(run, "sgawp", cfg, trainer=tr, progress=False)
  n = env.trace_count
  loop.train(dataclasses.replace(run, total_steps=448), "sgawp", cfg, trainer=tr,
             progress=False)
  assert env.trace_count == n  # other chunk lengths: no new trace


def test_only_row_scalars_leave_the_device(trainer):
  tr, _ = trainer
  state = jax.eval_shape(tr._init)
  _, row = jax.eval_shape(tr._chunk, state, jnp.int32(3))
  finite = row.pop(loop.FINITE)  # one flag per learned leaf and seed, for the divergence check
  assert finite.shape == (2, len(tr._watched)) and finite.dtype == jnp.bool_  # [S, L]
  assert all(v.shape == (2,) for v in row.values()), {k: v.shape for k, v in row.items()}


def test_determinism_and_resume_equal_uninterrupted(trainer, tmp_path):
  tr, cfg = trainer
  run, _ = tiny(total_steps=960)
  full = loop.train(run, "sgawp", cfg, trainer=tr, out=str(tmp_path / "a"), progress=False)
  again = loop.train(run, "sgawp", cfg, trainer=tr, out=str(tmp_path / "b"), progress=False)
  np.testing.assert_equal(strip(full), strip(again))
  part = loop.train(dataclasses.replace(run, total_steps=320), "sgawp", cfg, trainer=tr,
                    out=str(tmp_path / "c"), progress=False)
  rest = loop.train(run, "sgawp", cfg, trainer=tr, out=str(tmp_path / "c"), resume=True,
                    progress=False)
  assert part[-1]["step"] == 320 and rest[-1]["step"] == 960
  np.testing.assert_equal(strip(rest), strip(full))  # history re-read from metrics.csv
  assert strip(read(tmp_path / "c" / "metrics.csv")) == strip(read(tmp_path / "a" /
                                                                   "metrics.csv"))


def _baseline_config(algo):
  cfg = algos.get(algo).default()
  if algo.startswith("ppo"):  # 4 envs x 10 steps = 40 env steps per iteration
    return dataclasses.replace(cfg, num_envs=4, unroll_length=10, hidden=(16, 16),
                               stagger_groups=1, num_minibatches=2, value_minibatches=2,
                               value_epochs=1)
  # The reference recipe at a small size: its delayed actor, multiplier steps per
  # iteration and staggered starts (the `first` mask) all go through the checkpoint.
  return dataclasses.replace(cfg, num_envs=4, updates_per_iter=4, lagrange_steps_per_iter=4,
                             lagrange_warmup_steps=0, stagger_groups=2, learning_starts=64,
                             buffer=BufferConfig(capacity=1000),
                             lagrange=dataclasses.replace(cfg.lagrange, lr=1e-3, cost_limit=0.5),
                             learner=dataclasses.replace(cfg.learner, hidden=(16, 16),
                                                         batch_size=32))


@pytest.mark.parametrize("algo", ["ppo-lag", "sac-lag"])
def test_baseline_resume_equals_uninterrupted(algo, tmp_path):
  """One on-policy and one off-policy baseline, both Lagrangian (multiplier, cost critic
  or cost value, normaliser and replay ring all go through the checkpoint)."""
  run, _ = tiny(total_steps=960)
  cfg = _baseline_config(algo)
  env = PointMassEnv(40)
  alg = algos.get(algo).build(env, cfg, episode_length=40, eval_episodes=2)
  tr = loop.Trainer(alg, run)
  full = loop.train(run, algo, cfg, trainer=tr, out=str(tmp_path / "a"), progress=False)
  part = loop.train(dataclasses.replace(run, total_steps=320), algo, cfg, trainer=tr,
                    out=str(tmp_path / "c"), progress=False)
  rest = loop.train(run, algo, cfg, trainer=tr, out=str(tmp_path / "c"), resume=True,
                    progress=False)
  assert part[-1]["step"] == 320 and rest[-1]["step"] == 960
  np.testing.assert_equal(strip(rest), strip(full))
  assert "lagrange_multiplier" in full[-1] and math.isfinite(full[-1]["eval_reward"])
  if algo == "sac-lag":
    assert any(r["lagrange_multiplier"] > 0 for r in full)  # the multiplier moved


def test_out_dir_refusals_and_overwrite(trainer, tmp_path):
  tr, cfg = trainer
  run, _ = tiny(total_steps=320)
  out = str(tmp_path / "r")
  loop.train(run, "sgawp", cfg, trainer=tr, out=out, progress=False)
  with pytest.raises(ValueError, match="holds a run; pass --resume.*--overwrite"):
    loop.train(run, "sgawp", cfg, trainer=tr, out=out, progress=False)
  assert json.load(open(os.path.join(out, "config.json")))["code"]  # the commit, recorded
  # Resume with a changed seed: refused, naming the field.
  other = loop.Trainer(tr.alg, dataclasses.replace(run, seed=7))
  with pytest.raises(ValueError, match=r"run\.seed \(stored 0, requested 7\)"):
    loop.train(dataclasses.replace(run, seed=7), "sgawp", cfg, trainer=other, out=out,
               resume=True, progress=False)
  # Overwrite clears the old checkpoints: the new run's are the only ones.
  loop.train(dataclasses.replace(run, total_steps=160), "sgawp", cfg, trainer=tr, out=out,
             overwrite=True, progress=False)
  assert [n for n in os.listdir(os.path.join(out, "checkpoints")) if n.isdigit()] == ["160"]
  with pytest.raises(ValueError, match="nothing to resume.*drop --resume"):
    loop.train(run, "sgawp", cfg, trainer=tr, out=str(tmp_path / "none"), resume=True,
               progress=False)


def _cli(out, steps, *extra):
  cmd = [sys.executable, "-m", "sgawp_jax.cli.main", "train", *TINY, "--seeds", "2",
         "--total-steps", str(steps), "--checkpoint-every", "160", "--out", out, *extra]
  return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


# Three CLI processes (~55 s cold): under -m slow. Resume equality in-process stays in the
# default suite (test_determinism_and_resume_equal_uninterrupted, the baselines' resume).
@pytest.mark.slow
def test_kill_9_then_resume_gives_the_uninterrupted_metrics(tmp_path):
  """Subprocesses share the suite's persistent XLA cache (conftest), so only the first
  of the three compiles. The victim is killed right after its first checkpoint (160
  steps), so 2,400 steps leave it 14 more checkpoints to die before."""
  steps = 2400
  full = _cli(str(tmp_path / "full"), steps)
  assert full.wait(timeout=600) == 0, full.stderr.read().decode()[-2000:]
  victim = _cli(str(tmp_path / "k"), steps)
  ckpts = tmp_path / "k" / "checkpoints"
  deadline = time.time() + 300
  while time.time() < deadline and not (ckpts.exists() and
                                        any(n.isdigit() for n in os.listdir(ckpts))):
    time.sleep(0.05)
  victim.send_signal(signal.SIGKILL)
  victim.wait()
  metrics = tmp_path / "k" / "metrics.csv"
  done = read(metrics) if metrics.exists() else []
  assert not done or int(done[-1]["step"]) < steps  # it really died mid-run
  rest = _cli(str(tmp_path / "k"), steps, "--resume")
  assert rest.wait(timeout=600) == 0, rest.stderr.read().decode()[-2000:]
  a = strip(read(tmp_path / "full" / "metrics.csv"))
  b = strip(read(tmp_path / "k" / "metrics.csv"))
  assert len(a) == 2 * (steps // 160) and a == b


def test_bad_input_gives_clear_errors(trainer):
  with pytest.raises(ValueError, match="unknown algorithm 'nope'; choose one of sgawp, ppo"):
    train_cli.parse_train(["--algo", "nope"])
  with pytest.raises(ValueError, match="unknown combination"):
    train_cli.parse_train(["--combo", "PPO-SPSAC"])
  with pytest.raises(ValueError, match="--combo applies to an algorithm with named configs"):
    train_cli.parse_train(["--algo", "ppo", "--combo", "SAC-SPSAC"])
  cmd = train_cli.parse_train(["--algo", "sac-lag", "--lagrange.cost-limit", "10"])
  assert cmd.config.lagrange.cost_limit == 10.0 and cmd.output.out == "runs/sac-lag"
  with pytest.raises(ValueError, match="num_envs must be positive"):
    train_cli.parse_train(["--num-envs", "0"])
  run, cfg = tiny(log_every=100, eval_every=200, checkpoint_every=200)
  with pytest.raises(ValueError, match="log_every .100. must be a multiple of the .* 8 env"):
    loop.train(run, "sgawp", cfg)
  with pytest.raises(ValueError, match="eval_every .* multiple of log_every"):
    tiny(eval_every=200)[0].validate()
  with pytest.raises(ValueError, match="resume needs an output directory"):
    loop.train(tiny()[0], "sgawp", cfg, trainer=trainer[0], resume=True)
  with pytest.raises(ValueError, match="unknown fake env"):
    loop.train(tiny(env="fake:Nope")[0], "sgawp", cfg)


def test_progress_text_never_shows_nan():
  rows = [{"episode_reward": math.nan, "episode_cost": math.nan}]
  s = progress.postfix(1234.0, None, rows)
  assert "nan" not in s.lower() and "train episodes R/C -" in s and "last eval ER/ESC -" in s
  s = progress.postfix(10.0, (1.5, 2.0), [{"episode_reward": 3.0, "episode_cost": 4.0}])
  assert "last eval ER/ESC 1.50/2.0" in s and "R/C 3.00/4.0" in s


def test_eval_command_reloads_a_checkpoint(trainer, tmp_path):
  tr, cfg = trainer
  run, _ = tiny(total_steps=320)
  out = str(tmp_path / "e")
  loop.train(run, "sgawp", cfg, trainer=tr, out=out, progress=False)
  res = train_cli.evaluate_run(out, episodes=3)
  assert res["step"] == 320 and res["episodes"] == 3 and len(res["per_seed"]) == 2
  assert os.path.exists(os.path.join(out, "eval_320.json"))
  for k in ("eval_reward", "eval_cost", "task_eval_reward", "task_eval_cost"):
    assert math.isfinite(res["mean"][k])
  with pytest.raises(ValueError, match="no checkpoint at step 5"):
    train_cli.evaluate_run(out, episodes=3, step=5)


def test_resume_accepts_a_field_added_since_at_its_default(tmp_path):
  """A run stored before a config field existed resumes when the field is requested at
  the current default (the behaviour from before it); any other value is a difference."""
  out = tmp_path / "old"
  (out / "checkpoints" / "16").mkdir(parents=True)
  run = {"total_steps": 32, "seed": 0}
  stored = {"algo": "x", "config": {"a": 1, "sub": {"b": 2}}, "run": run}
  (out / "config.json").write_text(json.dumps(stored))
  defaults = {"config": {"a": 0, "new": False, "sub": {"b": 0, "new_b": 0.5}}}
  want = {"algo": "x", "config": {"a": 1, "new": False, "sub": {"b": 2, "new_b": 0.5}},
          "run": {**run, "total_steps": 64}}
  rundir.prepare(str(out), want, resume=True, overwrite=False, defaults=defaults)
  # Not rewritten until the checkpoint is restored (the loop writes it then).
  assert json.loads((out / "config.json").read_text()) == stored
  (out / "config.json").write_text(json.dumps(stored))
  bad = {**want, "config": {**want["config"], "new": True,
                            "sub": {"b": 2, "new_b": 0.7}}}
  with pytest.raises(ValueError, match=r"config.new \(stored None, requested True\); "
                                       r"config.sub.new_b"):
    rundir.prepare(str(out), bad, resume=True, overwrite=False, defaults=defaults)
  with pytest.raises(ValueError, match="config.new"):  # without defaults: as before
    rundir.prepare(str(out), want, resume=True, overwrite=False)
