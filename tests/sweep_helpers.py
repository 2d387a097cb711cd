"""A tiny sweep on the fake env, trained once per test process and shared by
test_sweep.py and test_tables_plots.py (the notebook test executes against it).

Grid: envs `fake:Nope` (fails at make_env: the error-recording path) and
`fake:PointMass`, x SGAWP DDPG-SPDDPG with and without curiosity; 2 seeds, 1,024 env
steps per seed, 16-unit networks: two small compiles (cached on disk by conftest).
"""

from __future__ import annotations

import os
from typing import Any

_SMALL = """num_envs = 4
learning_starts = 64
updates_per_iter = 1
"buffer.capacity" = 2048
"task.hidden" = [16, 16]
"safety.hidden" = [16, 16]
"""

TINY = f"""
[sweep]
name = "tiny"
envs = ["fake:Nope", "fake:PointMass"]
seeds = 2
budget = "tiny"
final_eval_episodes = 3
cost_limit = 5.0

[budget.tiny]
total_steps = 1024
log_every = 128
eval_every = 256
checkpoint_every = 256
eval_episodes = 2
episode_length = 50

[[algo]]
label = "sgawp-DDPG-SPDDPG"
name = "sgawp"
combo = "DDPG-SPDDPG"
[algo.config]
{_SMALL}"curiosity.hidden" = [16]
"curiosity.feature_dim" = 8

[[algo]]
label = "sgawp-DDPG-SPDDPG-nocuriosity"
name = "sgawp"
combo = "DDPG-SPDDPG"
[algo.config]
{_SMALL}"curiosity.enabled" = false
"""

_CACHE: dict[str, Any] = {}


def write_file(directory: str, text: str = TINY, name: str = "tiny.toml") -> str:
  os.makedirs(directory, exist_ok=True)
  path = os.path.join(directory, name)
  with open(path, "w") as f:
    f.write(text)
  return path


def tiny_sweep(tmp_path_factory: Any) -> dict[str, Any]:
  """`{"file", "out", "stdout", "exit_code"}` of the tiny sweep, run on first use."""
  if not _CACHE:
    import contextlib
    import io
    from sgawp_jax.sweeps import runner as sweep_run
    base = str(tmp_path_factory.mktemp("tiny_sweep"))
    path = write_file(base)
    out = os.path.join(base, "runs", "tiny")
    buf = io.StringIO()
    code = 0
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
      try:
        sweep_run.main([path, "--out", out])
      except SystemExit as e:  # the fake:Nope cells fail: the sweep says so in its exit
        code = e.code
    _CACHE.update(file=path, out=out, stdout=buf.getvalue(), exit_code=code)
  return _CACHE
