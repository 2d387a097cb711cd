"""Run directories: only a run is ever deleted, the commit is recorded, and a refused or
failed start leaves the directory as it was."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from sgawp_jax.training import rundir

META = {"algo": "ppo", "config": {"a": 1}, "run": {"total_steps": 32, "seed": 0},
        "code": "abc1234"}


def test_overwrite_refuses_a_folder_that_is_not_a_run(tmp_path):
  out = tmp_path / "mydata"
  (out / "chapter").mkdir(parents=True)
  (out / "thesis.tex").write_text("my own work")
  for overwrite in (False, True):
    with pytest.raises(ValueError, match=r"not a run directory \(it holds chapter, "
                                         r"thesis.tex\); nothing there was touched"):
      rundir.prepare(str(out), META, resume=False, overwrite=overwrite)
  assert (out / "thesis.tex").read_text() == "my own work" and (out / "chapter").is_dir()
  (out / "config.json").write_text("{not json")  # a config.json of something else
  with pytest.raises(ValueError, match="not a run directory"):
    rundir.prepare(str(out), META, resume=False, overwrite=True)
  assert (out / "thesis.tex").exists()


def test_overwrite_replaces_a_run_but_never_the_working_directory(tmp_path, monkeypatch):
  out = tmp_path / "run"
  rundir.prepare(str(out), META, resume=False, overwrite=False)
  assert rundir.is_run_dir(str(out))
  (out / "metrics.csv").write_text("step\n")
  with pytest.raises(ValueError, match="holds a run; pass --resume"):
    rundir.prepare(str(out), META, resume=False, overwrite=False)
  monkeypatch.chdir(out)
  with pytest.raises(ValueError, match="holds the working directory"):
    rundir.prepare(".", META, resume=False, overwrite=True)
  with pytest.raises(ValueError, match="holds the working directory"):
    rundir.prepare(str(out), META, resume=False, overwrite=True)
  monkeypatch.chdir(tmp_path)
  new = {**META, "config": {"a": 2}}
  rundir.prepare(str(out), new, resume=False, overwrite=True)
  assert sorted(os.listdir(out)) == ["config.json"]
  assert json.loads((out / "config.json").read_text()) == new


def test_out_that_is_a_file_is_refused(tmp_path):
  f = tmp_path / "notes.txt"
  f.write_text("x")
  with pytest.raises(ValueError, match="is a file, not a directory"):
    rundir.prepare(str(f), META, resume=False, overwrite=True)
  assert f.read_text() == "x"


def test_resume_checks_without_writing(tmp_path):
  out = tmp_path / "run"
  rundir.prepare(str(out), META, resume=False, overwrite=False)
  (out / "checkpoints" / "16").mkdir(parents=True)
  before = (out / "config.json").read_text()
  longer = {**META, "run": {**META["run"], "total_steps": 64}, "code": "def5678+dirty"}
  rundir.prepare(str(out), longer, resume=True, overwrite=False)  # another commit: fine
  assert (out / "config.json").read_text() == before
  with pytest.raises(ValueError, match=r"run.seed \(stored 0, requested 3\)"):
    rundir.prepare(str(out), {**longer, "run": {**longer["run"], "seed": 3}}, resume=True,
                   overwrite=False)
  assert (out / "config.json").read_text() == before


def test_code_version_names_a_commit():
  v = rundir.code_version()
  assert v == "unknown" or len(v.removesuffix("+dirty")) >= 7


def test_code_version_is_dirty_for_code_not_for_results(tmp_path):
  git = lambda *a: subprocess.run(["git", "-C", str(tmp_path), *a], check=True,
                                  capture_output=True)
  git("init", "-q")
  (tmp_path / "experiments" / "results").mkdir(parents=True)
  (tmp_path / "experiments" / "results" / "table.csv").write_text("a\n")
  (tmp_path / "code.py").write_text("x = 1\n")
  git("add", "-A")
  git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
  clean = rundir.code_version(str(tmp_path))
  assert len(clean) >= 7 and not clean.endswith("+dirty")
  (tmp_path / "experiments" / "results" / "table.csv").write_text("a\nb\n")  # a sweep writes
  assert rundir.code_version(str(tmp_path)) == clean
  (tmp_path / "code.py").write_text("x = 2\n")
  assert rundir.code_version(str(tmp_path)) == clean + "+dirty"
