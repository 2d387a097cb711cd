"""What a sweep cell's stored run holds, and whether it still is the cell the file gives.

    <out>/<env>/<label>/              the run directory; `config.json` records the configs,
                                      the project's commit and the env's fingerprint
    <out>/<env>/<label>.status.json   the cell's status (`read_status` / `write_status`)

A stored run matches a cell when every key that decides the run (the algorithm, its
config and the run config, JSON-normalised, fields added since the run was written filled
in at their defaults) is equal, apart from keys neither config reads and a longer
`run.total_steps` (which resumes the same run), and its env's fingerprint agrees
(`env.scene` / `env.model` / `env.task`, where it recorded one). `changed_keys` names the
keys that differ; `find_reusable` finds a finished run of the same cell in a sibling
sweep; `skip_reason` says why a cell is not run.
"""

from __future__ import annotations

import datetime
import functools
import glob
import json
import math
import os
from typing import Any

from sgawp_jax.training import rundir
from sgawp_jax.sweeps import spec as sw
from sgawp_jax.sweeps.lock import _side


def cell_dir(out: str, cell: sw.Cell) -> str:
  return os.path.join(out, cell.env, cell.algo.label)


TIME_FORMAT = "%Y-%m-%dT%H:%M:%S%z"
"""How status files write `started` and `finished`."""


def read_status(d: str) -> dict[str, Any] | None:
  try:
    with open(_side(d, ".status.json")) as f:
      return json.load(f)
  except (FileNotFoundError, json.JSONDecodeError):
    return None


def attempt_wall_s(d: str, status: dict[str, Any]) -> float:
  """Wall seconds the attempt behind `status` used. One killed before it wrote its end
  (status still "running", no `wall_s`) counts to its last metrics row (the loop's
  `wall_s` column restarts with each attempt), 0 where it wrote no row."""
  if status.get("wall_s") is not None:
    return float(status["wall_s"])
  path = os.path.join(d, "metrics.csv")
  try:
    started = datetime.datetime.strptime(status["started"], TIME_FORMAT)
    if os.path.getmtime(path) < started.timestamp():
      return 0.0  # the file is older than the attempt: it wrote no row
    rows = rundir.read_csv(path)
  except (KeyError, TypeError, ValueError, OSError):
    return 0.0
  walls = [r["wall_s"] for r in rows if math.isfinite(r.get("wall_s", math.nan))]
  return float(walls[-1]) if walls else 0.0


def write_status(d: str, **status: Any) -> None:
  os.makedirs(os.path.dirname(d), exist_ok=True)
  rundir.atomic_write(_side(d, ".status.json"), json.dumps(status, indent=2) + "\n")


def last_checkpoint(d: str) -> int | None:
  ck = os.path.join(d, "checkpoints")
  steps = [int(n) for n in os.listdir(ck) if n.isdigit()] if os.path.isdir(ck) else []
  return max(steps) if steps else None


def cell_meta(cell: sw.Cell) -> dict[str, Any]:
  """The parts of config.json that decide the run (as stored: JSON-normalised)."""
  from sgawp_jax.training.config import to_dict  # pylint: disable=g-import-not-at-top
  return json.loads(json.dumps({"algo": cell.algo.name, "config": to_dict(cell.config),
                                "run": to_dict(cell.run)}))


@functools.lru_cache(maxsize=None)
def env_fingerprint(env: str, scene: str | None) -> dict[str, str] | None:
  """The fingerprint of the env a cell would train on here (None for test envs)."""
  from sgawp_jax.training.loop import make_env  # pylint: disable=g-import-not-at-top
  fp = getattr(make_env(env, None, scene), "fingerprint", None)
  return fp() if fp is not None else None


def env_changes(cell: sw.Cell, stored: dict[str, Any]) -> list[str]:
  """The dotted keys (`env.model`, `env.task`) in which the env a stored config.json
  records differs from the env the cell would get now; the env is built only for a run
  that recorded one."""
  if not stored.get("env"):
    return []
  now = env_fingerprint(cell.run.env, cell.run.scene)
  return [f"env.{k}" for k in rundir.env_changes(stored["env"], now)]


def env_unrecorded(c: sw.Cell, d: str) -> bool:
  """Whether the run stored in `d` records no env fingerprint although its env has one
  (runs written before config.json recorded it): its env cannot be compared with
  today's, so a scene change since it ran goes unseen (its status file's `code` names
  the commit that ran it)."""
  try:
    with open(os.path.join(d, "config.json")) as f:
      stored = json.load(f)
  except (FileNotFoundError, json.JSONDecodeError):
    return False
  return not stored.get("env") and env_fingerprint(c.run.env, c.run.scene) is not None


def find_reusable(cell: sw.Cell, out: str) -> str | None:
  """A finished run of exactly this cell's configs in a sibling sweep (same results
  root), e.g. SGAWP DDPG-SPDDPG on PointPush2 is in `main` and in both ablations."""
  flat_want = sw._flatten(cell_meta(cell))  # pylint: disable=protected-access
  root = os.path.dirname(os.path.abspath(out))
  for src in sorted(glob.glob(os.path.join(root, "*", cell.env, "*", "config.json"))):
    src = os.path.dirname(src)
    if os.path.abspath(src) == os.path.abspath(cell_dir(out, cell)):
      continue
    st = read_status(src) or {}
    if st.get("status") != "done" or not os.path.exists(os.path.join(src, "final_eval.json")):
      continue
    with open(os.path.join(src, "config.json")) as f:
      stored = json.load(f)
    have = sw._flatten(with_defaults(stored))  # pylint: disable=protected-access
    unread = unread_keys(cell, stored)
    if all(have.get(k) == v for k, v in flat_want.items() if decides(k, unread)) \
        and not env_changes(cell, stored):
      return src
  return None


def with_defaults(meta: dict[str, Any]) -> dict[str, Any]:
  """A stored config.json's deciding parts with the fields added since it was written
  filled in at their defaults (new fields default to the old behaviour), JSON-normalised;
  a config that no longer parses is returned as stored (and so matches nothing new)."""
  from sgawp_jax.training import registry as algos  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.config import RunConfig, from_dict, to_dict  # pylint: disable=g-import-not-at-top
  try:
    spec = algos.get(meta["algo"])
    full = {"algo": meta["algo"], "config": to_dict(from_dict(spec.config_type, meta["config"])),
            "run": to_dict(from_dict(RunConfig, meta["run"]))}
  except (KeyError, TypeError, ValueError):
    return meta
  return json.loads(json.dumps(full))


def unread_keys(cell: sw.Cell, stored: dict[str, Any]) -> tuple[str, ...]:
  """Dotted keys (`config.lagrange`, ...) that neither the cell's config nor the stored
  run's reads (`unread()` of the config type, e.g. `SGAWPConfig`): a difference there
  cannot change a run. Read by both, or unknown, a key is compared."""
  from sgawp_jax.training import registry as algos  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.config import from_dict  # pylint: disable=g-import-not-at-top
  now = getattr(cell.config, "unread", None)
  if now is None or stored.get("algo") != cell.algo.name:
    return ()
  try:
    then = from_dict(algos.get(stored["algo"]).config_type, stored["config"]).unread()
  except (KeyError, TypeError, ValueError):
    return ()
  return tuple(f"config.{k}" for k in sorted(set(now()) & set(then)))


def decides(key: str, unread: tuple[str, ...]) -> bool:
  return not any(key == u or key.startswith(u + ".") for u in unread)


def changed_keys(c: sw.Cell, d: str) -> list[str]:
  """The dotted config keys in which the run stored in `d` differs from what the sweep
  file now gives the cell (e.g. a preset changed since it ran); [] if equal or if `d`
  holds no run. Keys that neither config reads are not compared (`unread_keys`)."""
  path = os.path.join(d, "config.json")
  if not os.path.exists(path):
    return []
  with open(path) as f:
    stored = json.load(f)
  have = sw._flatten(with_defaults(stored))  # pylint: disable=protected-access
  want = sw._flatten(cell_meta(c))  # pylint: disable=protected-access
  unread = unread_keys(c, stored)
  # A longer budget continues the same run (resumed from its last checkpoint).
  return sorted([k for k in set(have) | set(want)
                 if have.get(k) != want.get(k) and k != "run.total_steps"
                 and decides(k, unread)]
                + env_changes(c, stored))


def skip_reason(c: sw.Cell, d: str, retry_failed: bool, rerun_changed: bool = False) -> str | None:
  """Why the cell is skipped, or None to run it."""
  st = read_status(d)
  diff = changed_keys(c, d)
  if diff and not rerun_changed:
    return (f"its configs changed since it ran ({', '.join(diff[:4])}"
            f"{' ...' if len(diff) > 4 else ''}); --rerun-changed runs it again from scratch")
  if diff:
    return None
  if st and st.get("status") == "done" and st.get("total_steps") == c.run.total_steps \
      and os.path.exists(os.path.join(d, "final_eval.json")):
    return "done"
  if st and st.get("status") == "failed" and not retry_failed:
    return f"failed earlier ({st.get('error')}); --retry-failed runs it again"
  return None
