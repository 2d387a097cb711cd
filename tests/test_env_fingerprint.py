"""A run records the env it trained on (`SafetyEnv.fingerprint`), so that a stored run
whose env's physics or task changed since is told apart, on resume and in sweeps."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import envs
from envs import registry
from sgawp_jax.sweeps import runner as sweep_run
from sgawp_jax.sweeps import spec as sw
from sgawp_jax.sweeps import stored as sweep_stored
from sgawp_jax.training import registry as algos
from sgawp_jax.training import rundir
from sgawp_jax.training.config import RunConfig
from sgawp_jax.training.loop import make_env, run_meta

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_fingerprint_is_stable_and_tells_physics_from_task_changes():
  a = envs.make("CarButton1", backend="mujoco", scene="mjx").fingerprint()
  assert a == envs.make("CarButton1", backend="mujoco", scene="mjx").fingerprint()
  assert a["backend"] == "mujoco" and a["scene"] == "mjx"
  orig = envs.make("CarButton1", backend="mujoco", scene="original").fingerprint()
  assert orig["model"] != a["model"] and orig["task"] == a["task"]
  # A physics change (the Car's former condim-3 floor) changes the model's hash ...
  floor = envs.make("CarButton1", backend="mujoco", scene="mjx", floor_condim=3).fingerprint()
  assert floor["model"] != a["model"]
  # ... a reward change only the task's.
  reward = envs.make("CarButton1", backend="mujoco", scene="mjx", reward_goal=2.0).fingerprint()
  assert reward["model"] == a["model"] and reward["task"] != a["task"]
  mjx = envs.make("CarButton1", backend="mjx").fingerprint()
  assert mjx["backend"] == "mjx" and mjx["task"] == a["task"]


def _stored_env(env: str) -> dict[str, str]:
  with open(os.path.join(REPO, "experiments", "results", "main", env, "ppo",
                         "config.json")) as f:
    return json.load(f)["env"]


def test_task_digest_keeps_stored_hashes_and_ignores_new_fields_at_their_default():
  cfg = registry.resolve("CarButton2")
  # The digest runs have recorded: the hash of the dataclass repr without the fields
  # added since at their default (`vase_joint`) ...
  text = repr(cfg).replace(", vase_joint='planar'", "")
  assert registry.task_digest(cfg) == hashlib.sha256(text.encode()).hexdigest()[:16]
  # ... for which the committed main CarButton2 cells hold this value.
  assert registry.task_digest(cfg) == _stored_env("CarButton2")["task"]
  assert envs.make("CarButton2", backend="mujoco").fingerprint() == _stored_env("CarButton2")
  # The Car's free vases changed CarGoal2's physics and task: a run made on the former
  # planar vases is told apart.
  now = envs.make("CarGoal2", backend="mujoco").fingerprint()
  planar = envs.make("CarGoal2", backend="mujoco", vase_joint="planar").fingerprint()
  assert now["model"] != planar["model"] and now["task"] != planar["task"]

  @dataclasses.dataclass(frozen=True)
  class TaskConfig(registry.TaskConfig):  # the same config with a knob added later
    new_knob: float = 1.0

  grown = TaskConfig(**dataclasses.asdict(cfg))
  assert repr(grown) != repr(cfg)
  later = registry.DIGEST_IF_SET + ("new_knob",)
  assert registry.task_digest(grown, if_set=later) == registry.task_digest(cfg)
  moved = dataclasses.replace(grown, new_knob=2.0)
  assert registry.task_digest(moved, if_set=later) != registry.task_digest(cfg)
  # Without the entry the added field counts even at its default.
  assert registry.task_digest(grown, if_set=registry.DIGEST_IF_SET) != registry.task_digest(cfg)


def test_env_diff_compares_only_what_is_known_on_the_same_backend():
  fp = {"backend": "mujoco", "scene": "mjx", "model": "aa", "task": "tt"}
  assert rundir.env_diff(fp, dict(fp)) == []
  assert rundir.env_diff(fp, {**fp, "model": "bb"}) == [
      "env.model (stored 'aa', requested 'bb')"]
  assert rundir.env_diff(fp, {**fp, "task": "uu", "model": "bb"}) == [
      "env.model (stored 'aa', requested 'bb')", "env.task (stored 'tt', requested 'uu')"]
  # Unknown (a run stored before fingerprints, a test env) or another backend: no claim.
  assert rundir.env_diff(None, fp) == [] and rundir.env_diff(fp, None) == []
  assert rundir.env_diff(fp, {**fp, "backend": "mjx", "model": "bb"}) == []
  # Another scene on the same backend (a family's default scene changed): named as such.
  assert rundir.env_diff(fp, {**fp, "scene": "original", "model": "bb"}) == [
      "env.scene (stored 'mjx', requested 'original')"]
  # A resume sees it too; the rest of the config is compared as before.
  meta = {"algo": "ppo", "config": {}, "run": {"env": "PointGoal1", "total_steps": 10}}
  assert rundir.config_diff({**meta, "env": fp}, {**meta, "env": {**fp, "model": "bb"}}) == [
      "env.model (stored 'aa', requested 'bb')"]
  assert rundir.config_diff(meta, {**meta, "env": fp}) == []


def test_config_json_records_the_fingerprint_of_a_real_env_only():
  env = envs.make("PointGoal1", backend="mujoco")
  config = algos.get("ppo").default()
  meta = run_meta("ppo", "PPO", config, RunConfig(env="PointGoal1"), env)
  assert meta["env"] == env.fingerprint() and meta["obs_size"] == env.observation_size
  fake = run_meta("ppo", "PPO", config, RunConfig(env="fake:Bandit"), make_env("fake:Bandit"))
  assert "env" not in fake


def test_a_sweep_cell_whose_env_changed_is_named_changed(tmp_path, monkeypatch):
  monkeypatch.setenv("SGAWP_PHYSICS", "mujoco")
  sweep_stored.env_fingerprint.cache_clear()
  cell, = sw.cells(sw.load(os.path.join(REPO, "experiments", "main.toml")),
                   envs=["PointGoal2"], algos=["ppo"])
  d = tmp_path / "cell"
  d.mkdir()
  now = envs.make("PointGoal2", backend="mujoco").fingerprint()
  stored = sweep_stored.cell_meta(cell)
  write = lambda m: (d / "config.json").write_text(json.dumps(m))
  write(stored)  # written before fingerprints were recorded: nothing to compare
  assert sweep_run.changed_keys(cell, str(d)) == []
  write({**stored, "env": now})
  assert sweep_run.changed_keys(cell, str(d)) == []
  write({**stored, "env": {**now, "model": "0" * 16}})  # trained on another scene
  assert sweep_run.changed_keys(cell, str(d)) == ["env.model"]
  why = sweep_run.skip_reason(cell, str(d), retry_failed=False)
  assert "env.model" in why and "--rerun-changed" in why
