"""Sweep files: a grid of envs x algorithm entries x seeds, read from TOML.

    [sweep]
    name = "main"                      # results go to runs/<name>/<env>/<label>/
    envs = ["PointGoal2", "PointButton2"]
    seeds = 3                          # vmapped in one compiled program per cell
    budget = "cpu"                     # the [budget.<name>] used unless --budget says
    final_eval_episodes = 20           # per seed, per-episode outputs (box plots)

    [budget.cpu]                       # RunConfig fields
    total_steps = 300_000
    [budget.paper]
    total_steps = 8_000_000

    [[algo]]
    label = "sgawp-DDPG-SPDDPG-nocuriosity"   # directory and table name
    name = "sgawp"                     # registry name (sgawp_jax.training.registry)
    combo = "DDPG-SPDDPG"              # sgawp only: the paper's pair, or
    # preset = "guided-lagrangian"     # sgawp only: a named whole config
    config = { "curiosity.enabled" = false }  # dotted keys or nested tables
    run = { eval_episodes = 10 }       # RunConfig overrides of this entry
    envs = ["PointGoal2"]              # optional: the sweep's envs this entry runs on

    [published]                        # optional: another source's figures per cell, set
    source = "OmniSafe 0.5.0 ..."      # beside ours by `sgawp table` (mean, std over seeds)
    compare = "last"                   # ours beside them: "final", "train" or "last"
    PointGoal2.ppo-lag = { reward = [1.98, 0.5], cost = [41.2, 9.0] }

`[sweep] cost_limit` is the one cost limit of the grid: it is every cell's
`lagrange.cost_limit` (the multiplier's, the shield's and the budget's) and the dashed
line of the cost plots; an entry may not set another.

A cell is one (env, algo entry). Its config is the registry's (`registry.resolve`: the
default, the combo's or the preset's) with the entry's overrides applied by `dataclasses.replace` on nested fields (`override`); its RunConfig is
the budget's, with step counts fitted to the algorithm's iteration (`fit_run`). Running
cells is `sgawp_jax.sweeps.runner`; this module only reads and resolves.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from typing import Any

from sgawp_jax.training.config import RunConfig, check_numbers

SWEEP_KEYS = {"name", "envs", "seeds", "budget", "final_eval_episodes", "description",
              "cost_limit"}
ALGO_KEYS = {"label", "name", "combo", "preset", "config", "run", "envs"}


@dataclass(frozen=True)
class AlgoEntry:
  """One algorithm of the grid: a label, a registry name and flat dotted overrides."""

  label: str
  name: str
  combo: str | None = None
  preset: str | None = None
  envs: tuple[str, ...] | None = None
  """The sweep's envs this entry runs on (None: all of them)."""
  config: dict[str, Any] = field(default_factory=dict)
  run: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Cell:
  """One (env, algo entry) of a sweep; `index` is its place in the full grid (shards)."""

  index: int
  env: str
  algo: AlgoEntry
  run: RunConfig
  config: Any

  @property
  def key(self) -> str:
    return f"{self.env}/{self.algo.label}"


@dataclass(frozen=True)
class Sweep:
  name: str
  envs: tuple[str, ...]
  seeds: int
  budget: str
  budgets: dict[str, dict[str, Any]]
  algos: tuple[AlgoEntry, ...]
  final_eval_episodes: int = 20
  description: str = ""
  path: str = ""
  cost_limit: float | None = None
  """Every cell's `lagrange.cost_limit`, and the line drawn on the cost curves."""
  published: dict[str, Any] | None = None
  """`{"source", "compare", "rows": {env: {label: {"reward": [mean, std?], "cost": ...}}}}`
  (`_published`), or None."""


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
  """`{"a": {"b": 1}, "c.d": 2}` -> `{"a.b": 1, "c.d": 2}`."""
  out = {}
  for k, v in d.items():
    if isinstance(v, dict):
      out.update(_flatten(v, f"{prefix}{k}."))
    else:
      out[f"{prefix}{k}"] = v
  return out


def _coerce(value: Any, hint: Any, where: str) -> Any:
  """TOML values to the field's type: lists to tuples, ints to floats; a wrong type is an
  error naming `where` (a typo'd `true` for a width would otherwise reach XLA)."""
  origin = typing.get_origin(hint)
  args = typing.get_args(hint)
  if origin in (typing.Union, __import__("types").UnionType):
    if value is None and type(None) in args:
      return None
    hint = next(a for a in args if a is not type(None))
    origin = typing.get_origin(hint)
  if isinstance(value, list):
    if hint is tuple or origin is tuple:
      return tuple(value)
    raise ValueError(f"{where}: a list is not a valid {hint}")
  if hint is float and isinstance(value, int) and not isinstance(value, bool):
    return float(value)
  if hint in (int, float, bool, str) and not (type(value) is hint):
    raise ValueError(f"{where}: expected {hint.__name__}, got {value!r}")
  return value


def override(cfg: Any, flat: dict[str, Any], where: str = "config") -> Any:
  """A copy of the frozen dataclass `cfg` with dotted-key overrides applied.

    override(SGAWPConfig(), {"curiosity.enabled": False, "task.hidden": [256, 256]})

  Raises ValueError naming the bad key and the valid fields at that level.
  """
  nested: dict[str, dict[str, Any]] = {}
  direct: dict[str, Any] = {}
  for k, v in flat.items():
    head, _, rest = k.partition(".")
    (nested.setdefault(head, {}).__setitem__(rest, v) if rest else direct.__setitem__(head, v))
  names = {f.name for f in dataclasses.fields(cfg)}
  hints = typing.get_type_hints(type(cfg))
  kw = {}
  for k in list(direct) + list(nested):
    if k not in names:
      raise ValueError(f"{where}: {type(cfg).__name__} has no field {k!r} (fields: "
                       f"{', '.join(sorted(names))})")
  for k, v in direct.items():
    if dataclasses.is_dataclass(getattr(cfg, k)):
      raise ValueError(f"{where}.{k}: is a section ({type(getattr(cfg, k)).__name__}); set "
                       f"its fields, e.g. {k}.<field>")
    kw[k] = _coerce(v, hints[k], f"{where}.{k}")
  for k, sub in nested.items():
    inner = getattr(cfg, k)
    if not dataclasses.is_dataclass(inner):
      raise ValueError(f"{where}.{k}: is a value, not a section")
    kw[k] = override(inner, sub, f"{where}.{k}")
  return dataclasses.replace(cfg, **kw)


def algo_config(entry: AlgoEntry, cost_limit: float | None = None) -> Any:
  """The registry's config for `entry` (default, combo or preset) with its overrides and
  the sweep's `cost_limit`; ValueError naming the entry."""
  from sgawp_jax.training import registry  # pylint: disable=g-import-not-at-top
  where = f"algo {entry.label!r}"
  try:
    cfg = registry.resolve(entry.name, combo=entry.combo, preset=entry.preset)
  except ValueError as e:
    raise ValueError(f"{where}: {e}") from e
  flat = dict(entry.config)
  if cost_limit is not None and hasattr(cfg, "lagrange"):
    if "lagrange.cost_limit" in flat and flat["lagrange.cost_limit"] != cost_limit:
      raise ValueError(f"{where}: lagrange.cost_limit {flat['lagrange.cost_limit']} differs "
                       f"from the sweep's cost_limit {cost_limit}; a sweep has one limit")
    flat["lagrange.cost_limit"] = float(cost_limit)
  cfg = override(cfg, flat, f"{where} config")
  try:
    check_numbers(cfg)
    cfg.validate()
  except ValueError as e:
    raise ValueError(f"{where}: {e}") from e
  return cfg


def steps_per_iter(cfg: Any) -> int:
  """Env steps per seed of one iteration, from the config alone (no env needed)."""
  if hasattr(cfg, "steps_per_iter"):
    return int(cfg.steps_per_iter)  # SGAWP: both policies' envs
  if hasattr(cfg, "unroll_length"):
    return int(cfg.num_envs * cfg.unroll_length)  # on-policy rollout
  return int(cfg.num_envs)  # off-policy: one step of every env


def fit_run(run: RunConfig, spi: int) -> RunConfig:
  """`run` with its step counts on the algorithm's grid: `log_every` the nearest multiple
  of `spi`, eval/checkpoint cadences the nearest multiples of that, `total_steps` rounded
  *up* (a budget is a minimum)."""
  log = max(spi, round(run.log_every / spi) * spi)
  near = lambda v: max(1, round(v / log)) * log
  return dataclasses.replace(run, log_every=log, eval_every=near(run.eval_every),
                             checkpoint_every=near(run.checkpoint_every),
                             total_steps=math.ceil(run.total_steps / spi) * spi)


def _run_config(base: dict[str, Any], where: str) -> RunConfig:
  return override(RunConfig(), base, where)


def load(path: str) -> Sweep:
  """Parses and checks a sweep file (unknown keys and bad configs are errors here, before
  anything runs)."""
  with open(path, "rb") as f:
    try:
      d = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
      raise ValueError(f"{path}: {e}") from e
  unknown = set(d) - {"sweep", "budget", "algo", "published"}
  if unknown:
    raise ValueError(f"{path}: unknown section(s) {sorted(unknown)}; use [sweep], "
                     "[budget.<name>], [[algo]], [published]")
  sw = d.get("sweep", {})
  bad = set(sw) - SWEEP_KEYS
  if bad:
    raise ValueError(f"{path} [sweep]: unknown key(s) {sorted(bad)} (known: {sorted(SWEEP_KEYS)})")
  budgets = {k: _flatten(v) for k, v in d.get("budget", {}).items()}
  entries = []
  for i, a in enumerate(d.get("algo", [])):
    bad = set(a) - ALGO_KEYS
    if bad:
      raise ValueError(f"{path} [[algo]] #{i}: unknown key(s) {sorted(bad)} (known: "
                       f"{sorted(ALGO_KEYS)})")
    if "name" not in a:
      raise ValueError(f"{path} [[algo]] #{i}: needs a registry `name`")
    label = a.get("label", a["name"])
    if "/" in label or not label.strip():
      raise ValueError(f"{path} [[algo]] #{i}: label {label!r} must be a non-empty name "
                       "without '/'")
    only = a.get("envs")
    if only is not None:
      if not isinstance(only, list) or not set(only) <= set(sw.get("envs", [])):
        raise ValueError(f"{path} [[algo]] #{i} ({label}): envs {only!r} must be a list of "
                         f"the sweep's envs {sw.get('envs')}")
      only = tuple(only)
    entries.append(AlgoEntry(label=label, name=a["name"], combo=a.get("combo"),
                             preset=a.get("preset"), envs=only,
                             config=_flatten(a.get("config", {})),
                             run=_flatten(a.get("run", {}))))
  labels = [e.label for e in entries]
  if len(set(labels)) != len(labels):
    raise ValueError(f"{path}: duplicate algo labels {sorted({x for x in labels if labels.count(x) > 1})}")
  if not entries or not sw.get("envs"):
    raise ValueError(f"{path}: a sweep needs [sweep] envs and at least one [[algo]]")
  s = Sweep(name=sw.get("name", path.rsplit("/", 1)[-1].removesuffix(".toml")),
            envs=tuple(sw["envs"]), seeds=int(sw.get("seeds", 1)),
            budget=sw.get("budget", next(iter(budgets), "")), budgets=budgets,
            algos=tuple(entries), final_eval_episodes=int(sw.get("final_eval_episodes", 20)),
            description=sw.get("description", ""), path=path,
            cost_limit=sw.get("cost_limit"),
            published=_published(d["published"], path, tuple(sw["envs"]), labels)
            if "published" in d else None)
  for e in entries:
    algo_config(e, s.cost_limit)  # fail on a bad entry now, with its label
  for b in budgets:
    _run_config(budgets[b], f"{path} [budget.{b}]")
  return s


PUBLISHED_COMPARE = ("final", "train", "last")


def _published(d: dict[str, Any], path: str, envs: tuple[str, ...],
               labels: list[str]) -> dict[str, Any]:
  """Checks a `[published]` section: `source` (who published the figures, where),
  `compare` (which of our figures sits beside them: `final` evaluation, all `train`
  episodes, or the `last` training episodes; `sgawp_jax.analysis.tables`) and, per env and
  algo label, `reward` and `cost` as `[mean]` or `[mean, std]`, and optionally the row's
  own `compare`."""
  where = f"{path} [published]"
  if not isinstance(d.get("source"), str) or not d["source"].strip():
    raise ValueError(f"{where}: needs a `source` string saying whose figures these are")
  compare = d.get("compare", "final")
  if compare not in PUBLISHED_COMPARE:
    raise ValueError(f"{where}: compare {compare!r} must be one of {PUBLISHED_COMPARE}")
  rows: dict[str, dict[str, dict[str, Any]]] = {}
  for env, per in d.items():
    if env in ("source", "compare"):
      continue
    if env not in envs or not isinstance(per, dict):
      raise ValueError(f"{where}: {env!r} is not one of the sweep's envs {list(envs)}")
    for label, fig in per.items():
      if label not in labels:
        raise ValueError(f"{where} {env}.{label}: not an algo label of the sweep ({labels})")
      if not isinstance(fig, dict) or not {"reward", "cost"} <= set(fig) <= {
          "reward", "cost", "compare"}:
        raise ValueError(f"{where} {env}.{label}: needs `reward` and `cost` (and optionally "
                         "`compare`)")
      if fig.get("compare", compare) not in PUBLISHED_COMPARE:
        raise ValueError(f"{where} {env}.{label}: compare {fig['compare']!r} must be one of "
                         f"{PUBLISHED_COMPARE}")
      row: dict[str, Any] = {"compare": fig["compare"]} if "compare" in fig else {}
      for k in ("reward", "cost"):
        v = fig[k]
        ok = isinstance(v, list) and len(v) in (1, 2) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v) and (len(v) == 1 or v[1] >= 0)
        if not ok:
          raise ValueError(f"{where} {env}.{label}.{k}: {v!r} must be [mean] or [mean, std]")
        row[k] = [float(x) for x in v]
      rows.setdefault(env, {})[label] = row
  return {"source": d["source"].strip(), "compare": compare, "rows": rows}


def cells(sweep: Sweep, *, budget: str | None = None, total_steps: int | None = None,
          seeds: int | None = None, envs: list[str] | None = None,
          algos: list[str] | None = None) -> list[Cell]:
  """The grid's cells in file order (env-major), filtered; `index` counts the full grid,
  so a filter does not move a cell to another shard."""
  budget = budget or sweep.budget
  if budget and budget not in sweep.budgets:
    raise ValueError(f"{sweep.path}: no [budget.{budget}] (have: {sorted(sweep.budgets)})")
  for kind, want, have in (("env", envs, sweep.envs), ("algo", algos, [a.label for a in sweep.algos])):
    missing = sorted(set(want or []) - set(have))
    if missing:
      raise ValueError(f"{sweep.path}: {kind}(s) {missing} not in the sweep (have: {list(have)})")
  out = []
  for i, (env, a) in enumerate((e, a) for e in sweep.envs for a in sweep.algos):
    if (envs and env not in envs) or (algos and a.label not in algos) or \
        (a.envs is not None and env not in a.envs):
      continue
    try:
      cfg = algo_config(a, sweep.cost_limit)
    except ValueError as e:
      raise ValueError(f"{sweep.path} [[algo]] {e}") from e
    flat = {**sweep.budgets.get(budget, {}), **a.run, "env": env,
            "seeds": seeds or sweep.seeds}
    if total_steps is not None:
      flat["total_steps"] = total_steps
    where = f"{sweep.path} cell {env}/{a.label}"
    run = fit_run(_run_config(flat, f"{where} run"), steps_per_iter(cfg))
    try:
      run.validate(steps_per_iter(cfg))
    except ValueError as e:
      raise ValueError(f"{where}: {e}") from e
    out.append(Cell(index=i, env=env, algo=a, run=run, config=cfg))
  return out


def shard(all_cells: list[Cell], spec: str | None) -> list[Cell]:
  """`"i/n"`: the cells with `index % n == i` (disjoint shards covering the grid)."""
  if not spec:
    return all_cells
  try:
    i, n = (int(x) for x in spec.split("/"))
  except ValueError:
    raise ValueError(f"--shard must be i/n with integers, got {spec!r}") from None
  if not 0 <= i < n:
    raise ValueError(f"--shard {spec}: need 0 <= i < n")
  return [c for c in all_cells if c.index % n == i]
