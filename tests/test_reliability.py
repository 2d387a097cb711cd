"""Nothing lost, nothing silently wrong: numbers checked, divergence stopped before it is
checkpointed, NaN written as `nan`, a diverged policy never reported safe, unreadable
checkpoints skipped, a resume checked against the checkpoint's own config, write errors
as one line."""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from envs import fake
from sgawp_jax.training import algorithm as alg_mod
from sgawp_jax.training import loop, registry, rundir
from sgawp_jax.training.config import RunConfig, check_numbers


# ---- a tiny algorithm whose parameter turns non-finite on a chosen iteration ------------

@dataclasses.dataclass(frozen=True)
class ToyConfig:
  lr: float = 0.1
  blow_up_at: int = 0
  """Iteration from which the parameter is infinite (0: never)."""
  nan_loss_at: int = 0
  """Iteration from which the logged loss is NaN (0: never)."""


@struct.dataclass
class ToyCarry:
  params: jax.Array  # [S] the one learned number
  t: jax.Array  # [S] iterations done


class Toy:
  """`params` grows by `lr` per iteration; 4 env steps per iteration, no warm-up."""

  name, steps_per_iter, warmup_iters = "toy", 4, 0

  def __init__(self, config: ToyConfig):
    self.config = config

  def init(self, seeds):
    s = len(seeds)
    return ToyCarry(params=jnp.asarray(seeds, jnp.float32), t=jnp.zeros((s,), jnp.int32))

  def iteration(self, c, warmup=False):
    t = c.t + 1
    p = c.params + self.config.lr
    if self.config.blow_up_at:
      p = jnp.where(t >= self.config.blow_up_at, jnp.inf, p)
    loss = jnp.ones_like(c.params)
    if self.config.nan_loss_at:
      loss = jnp.where(t >= self.config.nan_loss_at, jnp.nan, loss)
    s = c.t.shape[0]
    return ToyCarry(params=p, t=t), alg_mod.Report(
        episodes=alg_mod.Episodes.zeros(s), cost=jnp.zeros((s,)), metrics={"loss": loss})

  def evaluate(self, c, keys):
    return {"eval_reward": c.params, "eval_cost": c.params * 0.0,
            "eval_cost_rate": c.params * 0.0}

  def scalars(self, c):
    return {"param": c.params}


def _train(out, steps, cfg=ToyConfig(), seeds=1, **kw):
  run = RunConfig(env="toy", seeds=seeds, total_steps=steps, log_every=4, eval_every=8,
                  checkpoint_every=8, max_to_keep=2)
  tr = loop.Trainer(Toy(cfg), run)
  return loop.train(run, "ppo", cfg, trainer=tr, out=str(out) if out else None,
                    tensorboard=False, progress=False, **kw)


# ---- numbers ------------------------------------------------------------------------------

@pytest.mark.parametrize("path,value,match", [
    ("task.actor_lr", math.nan, "task.actor_lr must be a finite number"),
    ("task.actor_lr", -1.0, "task.actor_lr \\(a learning rate\\) must be positive"),
    ("task.critic_lr", 0.0, "task.critic_lr \\(a learning rate\\) must be positive"),
    ("lagrange.lr", math.nan, "lagrange.lr must be a finite number"),
    ("lagrange.cost_limit", math.nan, "lagrange.cost_limit must be a finite number"),
    ("lagrange.cost_limit", math.inf, "lagrange.cost_limit must be a finite number"),
    ("safety.tau", math.nan, "safety.tau must be a finite number"),
])
def test_every_number_of_a_config_is_checked(path, value, match):
  cfg = registry.get("sgawp").default()
  head, leaf = path.split(".")
  bad = dataclasses.replace(cfg, **{head: dataclasses.replace(getattr(cfg, head), **{leaf: value})})
  with pytest.raises(ValueError, match=match):
    check_numbers(bad)
  from sgawp_jax.cli.train import parse_train  # pylint: disable=g-import-not-at-top
  with pytest.raises(ValueError, match=match):
    parse_train(["--" + path.replace("_", "-"), repr(value)])


def test_every_registered_default_passes_the_number_check():
  for name in registry.names():
    check_numbers(registry.get(name).default())
  with pytest.raises(ValueError, match="^lr must be a finite number"):
    check_numbers(dataclasses.replace(registry.get("ppo").default(), lr=math.nan))


# ---- divergence -------------------------------------------------------------------------

@pytest.mark.parametrize("cfg,what", [
    (ToyConfig(blow_up_at=5), r"parameter params is not finite at step 20 \(seed 0\)"),
    (ToyConfig(nan_loss_at=5), r"loss = nan at step 20 \(seed 0\)"),
])
def test_divergence_stops_before_it_is_checkpointed(tmp_path, cfg, what):
  out = tmp_path / "run"
  with pytest.raises(loop.TrainingDiverged, match=what + r"; nothing after it was "
                                                  r"checkpointed \(the newest checkpoint is "
                                                  r"step 16\)"):
    _train(out, 40, cfg)
  ck = sorted(int(n) for n in os.listdir(out / "checkpoints") if n.isdigit())
  assert ck == [8, 16]
  # The newest checkpoint holds finite parameters: 4 iterations of +0.1.
  tr = loop.Trainer(Toy(cfg), RunConfig(env="toy", total_steps=40, log_every=4,
                                        eval_every=8, checkpoint_every=8))
  from sgawp_jax.training.checkpoint import Checkpointer  # pylint: disable=g-import-not-at-top
  state, step = Checkpointer(str(out / "checkpoints"), 2, {}).restore(tr.abstract_state())
  assert step == 16 and np.allclose(state.alg.params, [0.4])
  # The diverged row is written, its NaN as `nan`; rows without evaluation keep empty cells.
  lines = (out / "metrics.csv").read_text().splitlines()
  head = lines[0].split(",")
  rows = [dict(zip(head, x.split(","))) for x in lines[1:]]
  assert [r["step"] for r in rows] == ["4", "8", "12", "16", "20"]
  assert rows[0]["eval_reward"] == "" and rows[1]["eval_reward"] != ""
  if cfg.nan_loss_at:
    assert rows[-1]["loss"] == "nan" and rows[-2]["loss"] == "1.0"
  else:
    assert rows[-1]["param"] == "inf"
  assert rows[-1]["eval_reward"] == ""  # no evaluation of a diverged state


def test_cli_divergence_is_one_line_and_a_failure(tmp_path):
  r = subprocess.run([sys.executable, "-m", "sgawp_jax.cli.main", "train", "--algo", "ppo",
                      "--env", "fake:PointMass", "--num-envs", "8", "--unroll-length", "16",
                      "--total-steps", "512", "--log-every", "128", "--eval-every", "256",
                      "--checkpoint-every", "256", "--lr", "1e9", "--value-lr", "1e9",
                      "--hidden", "8", "8", "--no-progress", "--out", str(tmp_path / "r")],
                     capture_output=True, text=True, timeout=600)
  assert r.returncode == 1, r.stderr[-2000:]
  lines = r.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith("sgawp train: training diverged: "), r.stderr


def test_a_non_finite_policy_is_never_reported_as_cost_zero():
  env = fake.make_fake("fake:PointMass", episode_length=20)
  from envs.wrappers import wrap_for_training  # pylint: disable=g-import-not-at-top
  env = wrap_for_training(env)
  keys = alg_mod.seed_keys([0, 1])
  dead = lambda p, o: jnp.full((o.shape[0], 2), jnp.nan) * p
  fine = lambda p, o: jnp.zeros((o.shape[0], 2)) * p
  params = jnp.ones((2,))
  res = alg_mod.evaluate_policies(env, {"dead": (dead, params), "fine": (fine, params)},
                                  keys, 3, 20, per_episode=True)
  for k in ("reward", "cost", "cost_rate"):
    assert np.isnan(res[f"dead_{k}"]).all() and np.isfinite(res[f"fine_{k}"]).all()
  assert np.isnan(res["dead_episode_costs"]).all()
  # One bad step in one episode marks that episode only.
  late = lambda p, o: jnp.where(o[:, :1] > 1e9, jnp.nan, 0.0) * jnp.ones((1, 2)) * p
  res = alg_mod.evaluate_policies(env, {"late": (late, params)}, keys, 3, 20)
  assert np.isfinite(res["late_cost"]).all()


# ---- checkpoints and resume ----------------------------------------------------------------

def _metrics(out):
  return [(r["step"], r["param"]) for r in rundir.read_csv(str(out / "metrics.csv"))]


@pytest.mark.parametrize("damage", ["arrays", "metadata", "folder"])
def test_an_unreadable_newest_checkpoint_falls_back_to_the_older_one(tmp_path, damage, capfd):
  full = _metrics_of(tmp_path / "full", 24)
  out = tmp_path / "run"
  _train(out, 16)
  newest = out / "checkpoints" / "16"
  if damage == "arrays":
    for root, _, files in os.walk(newest / "state"):
      for f in files:
        if "ocdbt" in root or f.startswith("manifest"):
          open(os.path.join(root, f), "w").close()
  elif damage == "metadata":
    open(newest / "meta" / "metadata", "w").close()
  else:
    for p in newest.iterdir():
      shutil.rmtree(p) if p.is_dir() else p.unlink()
  _train(out, 24, resume=True)
  err = capfd.readouterr().err
  assert "checkpoint at step 16" in err and "is unreadable" in err and "from step 8" in err
  assert _metrics(out) == full  # the resumed run equals the uninterrupted one


def _metrics_of(out, steps):
  _train(out, steps)
  return _metrics(out)


def test_resume_step_chooses_the_checkpoint(tmp_path):
  out = tmp_path / "run"
  _train(out, 16)
  open(out / "checkpoints" / "16" / "meta" / "metadata", "w").close()
  before = (out / "config.json").read_text()
  with pytest.raises(ValueError, match="checkpoint at step 16 .* is unreadable"):
    _train(out, 24, resume=True, resume_step=16)
  assert (out / "config.json").read_text() == before  # a failed resume rewrites nothing
  rows = _train(out, 24, resume=True, resume_step=8)
  assert [r["step"] for r in rows] == [4, 8, 12, 16, 20, 24]


def test_resume_refuses_a_checkpoint_of_another_run_config(tmp_path):
  out = tmp_path / "run"
  _train(out, 16)
  meta = json.loads((out / "config.json").read_text())
  meta["run"]["seed"] = 5  # config.json edited: the checkpoint is still seed 0's
  (out / "config.json").write_text(json.dumps(meta))
  run = RunConfig(env="toy", seed=5, total_steps=24, log_every=4, eval_every=8,
                  checkpoint_every=8, max_to_keep=2)
  with pytest.raises(ValueError, match=r"checkpoint at step 16 .* another run config .*"
                                       r"run.seed \(stored 0, requested 5\)"):
    loop.train(run, "ppo", ToyConfig(), trainer=loop.Trainer(Toy(ToyConfig()), run),
               out=str(out), resume=True, tensorboard=False, progress=False)
  assert json.loads((out / "config.json").read_text())["run"]["seed"] == 5


def test_resume_says_when_metrics_do_not_reach_the_checkpoint(tmp_path, capfd):
  out = tmp_path / "run"
  _train(out, 16)
  (out / "metrics.csv").unlink()
  rows = _train(out, 24, resume=True)
  assert "metrics.csv in" in capfd.readouterr().err
  assert [r["step"] for r in rows] == [20, 24]


def test_eval_of_a_run_without_checkpoints_creates_nothing(tmp_path):
  from sgawp_jax.training.evaluation import evaluate_run  # pylint: disable=g-import-not-at-top
  out = tmp_path / "run"
  rundir.prepare(str(out), {"algo": "ppo", "config": {}, "run": {}}, resume=False,
                 overwrite=False)
  with pytest.raises(ValueError, match="has no checkpoint to load"):
    evaluate_run(str(out), 1)
  assert sorted(os.listdir(out)) == ["config.json"]


# ---- write errors ---------------------------------------------------------------------------

def test_a_failed_write_names_the_file_and_leaves_no_temporary(tmp_path, monkeypatch):
  path = tmp_path / "metrics.csv"
  path.write_text("old\n")
  def full(_):
    raise OSError(errno.ENOSPC, "No space left on device")
  monkeypatch.setattr(rundir.os, "fsync", full)
  with pytest.raises(OSError, match="No space left on device") as e:
    rundir.atomic_write(str(path), "new\n")
  assert e.value.filename == str(path)
  assert path.read_text() == "old\n" and sorted(os.listdir(tmp_path)) == ["metrics.csv"]


def test_concurrent_writers_of_one_file_do_not_collide(tmp_path):
  """Two writers rewriting one file at once (a sweep's workers rebuilding manifest.json):
  neither may rename the other's temporary away (a shared temporary name did, and the
  losing worker died before running its cell); the file is always one writer's whole text."""
  import threading  # pylint: disable=g-import-not-at-top
  path = str(tmp_path / "manifest.json")
  errors: list[BaseException] = []
  texts = [f"{w}" * 4096 + "\n" for w in range(4)]
  def write(w):
    try:
      for _ in range(150):
        rundir.atomic_write(path, texts[w])
    except BaseException as e:  # pylint: disable=broad-except
      errors.append(e)
  threads = [threading.Thread(target=write, args=(w,)) for w in range(4)]
  for t in threads:
    t.start()
  for t in threads:
    t.join()
  assert not errors, errors[:3]
  assert open(path).read() in texts and os.listdir(tmp_path) == ["manifest.json"]


def _cli_train(out, steps, *extra):
  return subprocess.run(
      [sys.executable, "-m", "sgawp_jax.cli.main", "train", "--algo", "sac",
       "--env", "fake:PointMass", "--num-envs", "16", "--learning-starts", "512",
       "--total-steps", str(steps), "--log-every", "512", "--eval-every", "1024",
       "--checkpoint-every", "1024", "--no-progress", "--out", str(out), *extra],
      capture_output=True, text=True, timeout=600)


def test_unwritable_out_is_one_line(tmp_path):
  r = _cli_train("/proc/sgawp-run", 2048)
  assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr[-2000:]
  assert r.stderr.startswith("sgawp train: error: /proc/sgawp-run:")


@pytest.mark.slow
def test_a_disk_that_fills_leaves_the_run_resumable(tmp_path):
  """A 16 MiB tmpfs: the first checkpoint fits, then the disk is filled; the error is one
  line, and once space is freed `--resume` finishes the run (needs mount rights)."""
  mnt = tmp_path / "small"
  mnt.mkdir()
  if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)],
                    capture_output=True).returncode:
    pytest.skip("cannot mount a tmpfs here (needs root)")
  try:
    out = mnt / "run"
    r = _cli_train(out, 1024)
    assert r.returncode == 0, r.stderr[-2000:]
    free = shutil.disk_usage(mnt).free
    with open(mnt / "filler", "wb") as f:
      f.write(b"\0" * max(free - 64 * 1024, 0))
    r = _cli_train(out, 3072, "--resume")
    assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr[-3000:]
    assert "No space left on device" in r.stderr
    assert not any(n.endswith(".tmp") for n in os.listdir(out))
    (mnt / "filler").unlink()
    r = _cli_train(out, 3072, "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    assert max(x["step"] for x in rundir.read_csv(str(out / "metrics.csv"))) == 3072
  finally:
    subprocess.run(["umount", str(mnt)], capture_output=True)


# ---- smaller ------------------------------------------------------------------------------

def test_an_unknown_env_suggests_the_nearest_name():
  import envs  # pylint: disable=g-import-not-at-top
  with pytest.raises(ValueError, match="did you mean CarButton2\\?"):
    envs.resolve("CarButon2")
  with pytest.raises(ValueError, match="did you mean PointGoal1\\?"):
    envs.resolve("pointgoal1")
