"""A run directory one can kill, resume, re-run and compare: config.json, metrics.csv,
TensorBoard event files and orbax checkpoints.

    out/config.json        the algorithm's name and config, the run config, env sizes,
                           the env's fingerprint (`SafetyEnv.fingerprint`)
    out/metrics.csv        one row per seed and log step (rewritten atomically per chunk)
    out/tb/seed_<k>/       TensorBoard events of seed k (every numeric column)
    out/checkpoints/       orbax checkpoints of the whole training state
    out/timing.json        where the wall time went (compiles, chunks, evals, checkpoints)

Rules: a new run refuses a non-empty directory unless `overwrite` (which clears it
first); `resume` needs a checkpoint and a stored config that matches the requested one
in everything but `total_steps`. Files are written to a temporary name and renamed, so a
`kill -9` at any moment leaves either the old or the new version, never a torn one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import subprocess
import threading
from typing import Any

CSV_HEAD = ["step", "seed", "episode_reward", "episode_cost", "eval_reward", "eval_cost",
            "eval_cost_rate", "train_cost_rate", "env_steps_per_s", "wall_s"]
"""The columns every algorithm writes first, in this order; algorithm-specific ones follow
(SGAWP: `task_episode_*`, `task_eval_*`, `threshold`, `buffer_size`, `safety_kept_frac`,
losses; PPO: `kl`, `clip_frac`, ...; Lagrangian ones: `lagrange_multiplier`, ...).

`step` is env steps per seed. `episode_*` are the evaluated policy's training episodes
that ended since the previous row (empty if none did). `eval_*` are set on evaluation rows
only (ER, ESC and cost per step of the deterministic policy). `train_cost_rate` is the
training cost over all env steps so far (Safety Gym's cost rate). `env_steps_per_s`
counts all seeds, chunk time only (compilation is timed apart, in timing.json).
"""

RESUME_FREE = ("total_steps",)
"""Run-config fields a resume may change (the compiled program does not depend on them)."""


def atomic_write(path: str, text: str) -> None:
  """Writes `text` to `path` through a temporary file and a rename (atomic on POSIX).

  The temporary name is this writer's own (pid and thread): two processes rewriting one
  file at once (a sweep's workers each rebuilding manifest.json) must not rename each
  other's half-written file away; the last rename wins, whole."""
  tmp = f"{path}.{os.getpid()}.{threading.get_ident()}.tmp"
  try:
    with open(tmp, "w", newline="") as f:
      f.write(text)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except OSError as e:
    # The old version stays; no stray .tmp is left; the error names the file.
    try:
      os.remove(tmp)
    except OSError:
      pass
    raise OSError(e.errno, e.strerror or str(e), path) from e


def _diff(a: Any, b: Any, prefix: str = "", defaults: Any = None) -> list[str]:
  """Dotted names of the fields where two JSON-like trees differ (stored `a`, requested
  `b`). A key `a` lacks is no difference where `b` holds its value in `defaults` (same
  shape as `b`): the stored run was written before the field existed, and a new field's
  default is the behaviour from before it."""
  if isinstance(a, dict) and isinstance(b, dict):
    defaults = defaults if isinstance(defaults, dict) else {}
    out = []
    for k in sorted(set(a) | set(b)):
      if k not in a and k in defaults and b[k] == defaults[k]:
        continue
      out += _diff(a.get(k), b.get(k), f"{prefix}{k}.", defaults.get(k))
    return out
  if a != b:
    return [f"{prefix[:-1]} (stored {a!r}, requested {b!r})"]
  return []


def env_changes(stored: dict[str, str] | None, requested: dict[str, str] | None) -> list[str]:
  """The fields of the env a run trained on (`meta["env"]`, `SafetyEnv.fingerprint()`)
  that differ from the env requested now: `scene` (another scene, e.g. after a family's
  default scene changed; its model differs by construction, so only `scene` is named),
  `model` (the scene's physics changed), `task` (its rewards or costs). Compared only
  where both are known and on the same backend (a run written before fingerprints were
  recorded, a test env, or a run made on the other backend tells nothing here)."""
  if not stored or not requested or stored.get("backend") != requested.get("backend"):
    return []
  same_scene = stored.get("scene") == requested.get("scene")
  keys = ("model", "task") if same_scene else ("scene", "task")
  return [k for k in keys if stored.get(k) != requested.get(k)]


def env_diff(stored: dict[str, str] | None, requested: dict[str, str] | None) -> list[str]:
  """`env_changes` as `config_diff` names them: `env.model (stored ..., requested ...)`."""
  return [f"env.{k} (stored {stored[k]!r}, requested {requested[k]!r})"
          for k in env_changes(stored, requested)]


def config_diff(stored: dict[str, Any], requested: dict[str, Any],
                defaults: dict[str, Any] | None = None) -> list[str]:
  """The fields in which a stored run differs from a requested one, where a resume may
  not change them: all but `run.total_steps`, and the env's physics and task where both
  fingerprints are known (`env_diff`); the commit (`code`) and the env sizes never
  count."""
  skip = ("code", "obs_size", "action_size", "name", "env")
  free = lambda m: {**{k: v for k, v in m.items() if k not in skip},
                    "run": {k: v for k, v in m["run"].items() if k not in RESUME_FREE}}
  stored, requested = json.loads(json.dumps(stored)), json.loads(json.dumps(requested))
  return (_diff(free(stored), free(requested), "", defaults)
          + env_diff(stored.get("env"), requested.get("env")))


def machine() -> str:
  """What ran a run, for tables: CPU count and architecture, and the accelerator when JAX
  runs on one (e.g. `2 CPUs x86_64` or `16 CPUs x86_64, 1 x NVIDIA H100`)."""
  import platform  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  desc = f"{os.cpu_count() or 1} CPUs {platform.machine()}"
  devs = jax.devices()
  if devs and devs[0].platform != "cpu":
    desc += f", {len(devs)} x {devs[0].device_kind}"
  return desc


def code_version(root: str | None = None) -> str:
  """The project's commit (`<hash>`, `<hash>+dirty` with uncommitted changes, or `unknown`
  outside a git checkout): the configs' defaults move with the code, so a run records it.
  Changes under `experiments/results/` (the committed results a sweep is writing) are not
  changes of the code."""
  root = root or os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  try:
    head = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True, timeout=10).stdout.strip()
    dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no",
                            "--", ".", ":(exclude)experiments/results"],
                           capture_output=True, text=True, timeout=10).stdout.strip()
  except (OSError, subprocess.SubprocessError):
    return "unknown"
  return (head or "unknown") + ("+dirty" if head and dirty else "")


def is_run_dir(path: str) -> bool:
  """A directory this project wrote: its config.json names an algorithm and a run."""
  try:
    with open(os.path.join(path, "config.json")) as f:
      meta = json.load(f)
  except (OSError, ValueError):
    return False
  return isinstance(meta, dict) and "algo" in meta and isinstance(meta.get("run"), dict)


def _listing(path: str, n: int = 5) -> str:
  names = sorted(os.listdir(path))
  more = f" and {len(names) - n} more" if len(names) > n else ""
  return ", ".join(names[:n]) + more


def prepare(out: str, meta: dict[str, Any], *, resume: bool, overwrite: bool,
            defaults: dict[str, Any] | None = None) -> None:
  """Checks `out` for the requested start; for a new run, writes config.json (a resumed
  run's is written by `write_config` once its checkpoint has been restored).

  Raises ValueError (one clear line) for: a non-empty `out` without `resume` or
  `overwrite`; `overwrite` of a directory that is not a run directory (only runs are
  ever deleted), or that holds the working directory; `resume` without a checkpoint;
  `resume` with a config that differs in a field other than `run.total_steps` (all
  differing fields named). `defaults` (shaped like `meta`): the current code's default of
  each field, so a run stored before a field existed resumes when that field is requested
  at its default. `meta["code"]` (the commit) never counts as a difference.
  """
  meta = json.loads(json.dumps(meta))  # tuples become lists, as in the stored file
  defaults = json.loads(json.dumps(defaults)) if defaults is not None else None
  if resume and overwrite:
    raise ValueError("--resume and --overwrite exclude each other")
  if os.path.exists(out) and not os.path.isdir(out):
    raise ValueError(f"{out} is a file, not a directory; choose another --out")
  path = os.path.join(out, "config.json")
  busy = os.path.isdir(out) and bool(os.listdir(out))
  if resume:
    ckpt = os.path.join(out, "checkpoints")
    has_ckpt = os.path.isdir(ckpt) and any(n.isdigit() for n in os.listdir(ckpt))
    if not has_ckpt or not os.path.exists(path):
      raise ValueError(f"nothing to resume in {out}: no checkpoint there; drop --resume to "
                       "start a new run")
    try:
      with open(path) as f:
        stored = json.load(f)
      diff = config_diff(stored, meta, defaults)
    except (ValueError, KeyError, TypeError, AttributeError) as e:
      raise ValueError(f"cannot resume {out}: its config.json is unreadable ({e}); use "
                       "another --out for a new run") from e
    if diff:
      raise ValueError(f"--resume with a config that differs from the stored run in {out}: "
                       f"{'; '.join(diff)}. Only run.total_steps may change; use another "
                       "--out for a new run")
    return
  if busy:
    if not is_run_dir(out):
      raise ValueError(f"{out} is not empty and is not a run directory (it holds "
                       f"{_listing(out)}); nothing there was touched: choose another --out")
    if not overwrite:
      raise ValueError(f"{out} holds a run; pass --resume to continue it, --overwrite to "
                       "replace it, or choose another --out")
    here = os.path.realpath(os.getcwd())
    target = os.path.realpath(out)
    if here == target or here.startswith(target.rstrip(os.sep) + os.sep):
      raise ValueError(f"--overwrite would delete {out}, which holds the working directory; "
                       "choose another --out")
    shutil.rmtree(out)
  os.makedirs(out, exist_ok=True)
  write_config(out, meta)


def write_config(out: str, meta: dict[str, Any]) -> None:
  """Writes `out/config.json` atomically."""
  atomic_write(os.path.join(out, "config.json"), json.dumps(meta, indent=2) + "\n")


def _fmt(v: Any) -> str:
  """A cell: floats as `repr` (`nan`, `inf` included: a NaN loss is a value, not a gap)."""
  return repr(v) if isinstance(v, float) else str(v)


def read_csv(path: str) -> list[dict[str, Any]]:
  """metrics.csv rows with numbers parsed: an empty cell (no value on that row, e.g. the
  evaluation columns between evaluations, or no episode finished) and `nan` are both NaN."""
  with open(path, newline="") as f:
    rows = list(csv.DictReader(f))
  out = []
  for r in rows:
    d: dict[str, Any] = {}
    for k, v in r.items():
      if k in ("step", "seed"):
        d[k] = int(v)
      else:
        try:
          d[k] = float(v) if v != "" else math.nan
        except ValueError:
          d[k] = v
    out.append(d)
  return out


def _is_gap(key: str, value: Any, absent: tuple[str, ...]) -> bool:
  """An empty cell: a column this row has no value for. Training episodes' means are NaN
  only when no episode finished (the env's rewards and costs are finite)."""
  if key in absent:
    return True
  return (key.endswith(("episode_reward", "episode_cost")) and isinstance(value, float)
          and math.isnan(value))


class MetricsLog:
  """metrics.csv plus TensorBoard; on resume keeps the rows up to the restored step.

  Empty cells mean "no value on this row"; a computed NaN or infinity is written as
  `nan` / `inf`, so a diverged loss never looks like a missing evaluation.
  """

  def __init__(self, out: str, seeds: list[int], resume_step: int | None,
               tensorboard: bool = True):
    self.path = os.path.join(out, "metrics.csv")
    self.rows: list[dict[str, Any]] = []
    self._cells: list[dict[str, str]] = []  # the rows as written, gaps kept
    if resume_step is not None and os.path.exists(self.path):
      with open(self.path, newline="") as f:
        self._cells = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
      self.rows = [r for r in read_csv(self.path) if r["step"] <= resume_step]
    self.writers = {}
    if tensorboard:
      from tensorboardX import SummaryWriter  # pylint: disable=g-import-not-at-top
      for s in seeds:
        # purge_step hides events a killed run wrote after its last checkpoint.
        self.writers[s] = SummaryWriter(os.path.join(out, "tb", f"seed_{s}"),
                                        purge_step=None if resume_step is None
                                        else resume_step + 1, flush_secs=30)
    self._write()

  def _header(self) -> list[str]:
    head = list(CSV_HEAD)
    for r in self._cells:
      head += [k for k in r if k not in head]
    return head

  def _write(self) -> None:
    if not self._cells:
      return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=self._header(), restval="", lineterminator="\n")
    w.writeheader()
    w.writerows(self._cells)
    atomic_write(self.path, buf.getvalue())

  def append(self, rows: list[dict[str, Any]], absent: tuple[str, ...] = ()) -> None:
    """Adds rows; `absent`: the columns these rows have no value for (written empty)."""
    self.rows.extend(rows)
    self._cells.extend({k: "" if _is_gap(k, v, absent) else _fmt(v) for k, v in r.items()}
                       for r in rows)
    self._write()
    for r in rows:
      w = self.writers.get(r["seed"])
      if w is None:
        continue
      for k, v in r.items():
        if k not in ("step", "seed") and isinstance(v, (int, float)) and math.isfinite(v):
          w.add_scalar(k, v, global_step=r["step"])
      w.flush()

  def close(self) -> None:
    for w in self.writers.values():
      w.close()
