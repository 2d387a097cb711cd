"""experiments/gpu_bench.py runs end to end (its smallest variant, on the fake env, so it
cannot rot before a GPU meets it), writes its JSON as it goes and honours its budget."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "experiments", "gpu_bench.py")


def _run(tmp_path, *args: str) -> tuple[dict, str]:
  out = tmp_path / "bench.json"
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  p = subprocess.run([sys.executable, SCRIPT, "--tiny", "--out", str(out), *args], cwd=ROOT,
                     env=env, capture_output=True, text=True, timeout=300)
  assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
  return json.loads(out.read_text()), p.stdout


def test_tiny_variant_measures_everything(tmp_path):
  res, stdout = _run(tmp_path, "--envs", "fake:PointMass", "--train-env", "fake:PointMass",
                     "--algos", "ppo")
  assert res["complete"] and res["device"]["platform"] == "cpu"
  assert res["device"]["device_kind"]
  envs = res["env_steps"]
  assert [r["num_envs"] for r in envs] == [4, 8]
  assert all(r["steps_per_s"] > 0 and r["compile_s"] > 0 for r in envs)
  (train,) = res["training"]
  assert train["algo"] == "ppo" and train["seeds"] == 2 and train["steps_per_s"] > 0
  assert train["trained_iters_before"] >= 2 and train["env_steps"] > 0
  assert not any(g.get("error") for g in res["groups"]), res["groups"]
  assert "env-steps/s" in stdout and "device: cpu" in stdout


def test_budget_skips_and_still_writes(tmp_path):
  """A spent budget skips every measurement, and the JSON still says what happened."""
  res, stdout = _run(tmp_path, "--budget-s", "1", "--envs", "fake:PointMass")
  assert res["complete"] and res["device"] is not None
  assert res["env_steps"] == [] and res["training"] == []
  assert res["groups"] and all(g.get("skipped") == "total budget spent" for g in res["groups"])
  assert "skipped (budget)" in stdout


def test_nested_overrides():
  sys.path.insert(0, os.path.join(ROOT, "experiments"))
  try:
    import gpu_bench  # pylint: disable=g-import-not-at-top
  finally:
    sys.path.pop(0)
  from sgawp_jax.sgawp.config import SGAWPConfig  # pylint: disable=g-import-not-at-top
  cfg = gpu_bench._replace(SGAWPConfig(), {"num_envs": 7, "buffer.capacity": 99,
                                           "task.hidden": [8, 8]})
  assert cfg.num_envs == 7 and cfg.buffer.capacity == 99 and cfg.task.hidden == (8, 8)
  assert cfg.safety == SGAWPConfig().safety
  with pytest.raises(TypeError):
    gpu_bench._replace(SGAWPConfig(), {"no_such_field": 1})
