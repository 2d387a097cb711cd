"""Which scene `envs.make` builds when none is named, and the run config's `scene`."""

from __future__ import annotations

import pytest

import envs
from envs import registry
from sgawp_jax.training.config import RunConfig


def test_every_family_defaults_to_the_project_scene():
  for name in ("CarButton1", "CarGoal1", "CarPush1", "PointButton1", "DoggoButton1"):
    assert envs.make(name, backend="mujoco").scene_name == "mjx", name
  assert envs.make("CarButton1", backend="mujoco", scene="original").scene_name == "original"
  for name in envs.names():
    assert registry.default_scene(envs.resolve(name), "mujoco") == "mjx", name


def test_a_listed_family_defaults_to_the_original_scene_on_c_mujoco_only(monkeypatch):
  monkeypatch.setattr(registry, "ORIGINAL_SCENE_FAMILIES", (("Car", "Button"),))
  assert envs.make("CarButton1", backend="mujoco").scene_name == "original"
  assert envs.make("CarButton1", backend="mujoco", scene="mjx").scene_name == "mjx"
  for name in ("CarGoal1", "CarPush1", "PointButton1", "DoggoButton1"):
    assert envs.make(name, backend="mujoco").scene_name == "mjx", name
  # MJX cannot step the original scene, so the MJX backend keeps the project's scene.
  cfg = envs.resolve("CarButton2")
  assert registry.default_scene(cfg, "mjx") == "mjx"
  assert registry.default_scene(cfg, "mujoco") == "original"


def test_run_config_scene_is_checked():
  RunConfig(scene="original").validate()
  with pytest.raises(ValueError, match="scene must be 'mjx', 'original' or None"):
    RunConfig(scene="orig").validate()


def test_a_stored_run_is_rebuilt_in_the_scene_it_trained_in(monkeypatch):
  from envs import cpu_physics
  from sgawp_jax.training.evaluation import trained_scene
  monkeypatch.setattr(cpu_physics, "default_backend", lambda: "mujoco")
  meta = {"env": {"backend": "mujoco", "scene": "original", "model": "m", "task": "t"}}
  assert trained_scene(meta, None) == "original"  # trained when it was the default
  assert trained_scene(meta, "mjx") == "mjx"  # the run config named one
  assert trained_scene({}, None) is None  # no fingerprint: the env's default
  monkeypatch.setattr(cpu_physics, "default_backend", lambda: "mjx")
  assert trained_scene(meta, None) is None  # MJX has only the project's scene
