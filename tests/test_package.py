"""The package's shape: imports run one way between its folders, the public API a notebook
uses, the `sgawp` command's version, help and error handling, and the text files'
wording."""

from __future__ import annotations

import ast
import os
import subprocess

import pytest

from sgawp_jax.cli import main as cli
from sgawp_jax.cli import train as train_cli
from sgawp_jax.training import registry

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLOOR = {"envs": 0, "training": 1, "learners": 2, "sgawp": 3, "baselines": 3, "analysis": 3,
         "sweeps": 4, "cli": 5, "api": 6, "__init__": 7}


def _room(module: str) -> str | None:
  parts = module.split(".")
  if parts[0] == "envs":
    return "envs"
  if parts[0] == "sgawp_jax":
    return parts[1] if len(parts) > 1 else "__init__"
  return None


def _edges() -> list[tuple[str, str, str]]:
  """(file, from room, to room) for every import of another room, function-level too."""
  out = []
  for root, _, files in os.walk(os.path.join(REPO, "sgawp_jax")):
    for f in files:
      if not f.endswith(".py"):
        continue
      path = os.path.join(root, f)
      rel = os.path.relpath(path, REPO)[:-3].replace(os.sep, ".").removesuffix(".__init__")
      src = _room(rel)
      for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.ImportFrom) and node.module:
          mods = [f"{node.module}.{a.name}" for a in node.names] if node.module == "sgawp_jax" \
              else [node.module]
        elif isinstance(node, ast.Import):
          mods = [a.name for a in node.names]
        else:
          continue
        for m in mods:
          dst = _room(m)
          if dst and dst != src:
            out.append((rel, src, dst))
  return out


def test_imports_run_one_way_between_the_folders():
  edges = _edges()
  assert ("sgawp_jax.sgawp.agent", "sgawp", "learners") in edges  # the walk sees imports
  upward = [e for e in edges if FLOOR[e[2]] >= FLOOR[e[1]]]
  assert not upward, upward


def test_the_public_api():
  import sgawp_jax
  for name in ("train", "load_run", "evaluate", "SGAWPConfig", "RunConfig", "LearnerConfig",
               "LagrangeConfig", "PRESETS", "COMBOS", "preset", "combo",
               "three_point_threshold"):
    assert name in sgawp_jax.__all__ and hasattr(sgawp_jax, name), name
  assert list(sgawp_jax.PRESETS) == ["paper", "guided-lagrangian"]
  with pytest.raises(ValueError, match="not both"):
    sgawp_jax.train(env="fake:PointMass", preset="paper", config=sgawp_jax.SGAWPConfig())


def test_version_and_help(capsys):
  assert cli.main(["--version"]) == 0
  assert capsys.readouterr().out.startswith("sgawp ")
  for name in registry.names():
    with pytest.raises(SystemExit) as e:
      train_cli.parse_train(["--algo", name, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert len(text.splitlines()) <= 200, (name, len(text.splitlines()))
    assert "--env STR" in text and "--total-steps INT" in text
  with pytest.raises(SystemExit):
    train_cli.parse_train(["--help"])
  text = capsys.readouterr().out
  assert "--preset {paper,guided-lagrangian}" in text
  assert "--combo {SAC-SPSAC,SAC-SPDDPG,DDPG-SPSAC,DDPG-SPDDPG}" in text
  assert "(16) " in text  # the chosen config's defaults are shown
  with pytest.raises(SystemExit):
    train_cli.parse_train(["--preset", "guided-lagrangian", "--help"])
  assert "--action-repeat INT                (10) " in capsys.readouterr().out


def test_bad_input_is_one_line_and_a_bug_keeps_its_traceback(monkeypatch, capsys):
  def bug(argv):
    a, b = [1, 2, 3]  # noqa: F841  # a ValueError no check raised on purpose

  monkeypatch.setitem(cli.COMMANDS, "bug", bug)
  assert cli.main(["train", "--env", "fake:PointMass", "--num-envs", "0"]) == 2
  assert capsys.readouterr().err.strip() == "sgawp train: error: num_envs must be positive, got 0"
  with pytest.raises(ValueError, match="too many values to unpack"):
    cli.main(["bug"])


def test_the_project_speaks_of_itself():
  """No tracked text refers to how the project was built."""
  # The brackets keep this file from matching its own pattern.
  pattern = r"issu[e] [0-9]|issu[e]-[0-9]|\bsessio[n]|enginee[r]"
  try:
    res = subprocess.run(["git", "-C", REPO, "grep", "-niE", pattern],
                         capture_output=True, text=True, timeout=60)
  except (OSError, subprocess.SubprocessError):
    pytest.skip("git is not available")
  if res.returncode not in (0, 1):
    pytest.skip(f"not a git checkout: {res.stderr.strip()}")
  assert res.stdout == "", res.stdout[:2000]
