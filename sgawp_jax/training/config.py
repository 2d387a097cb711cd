"""The run's frozen config (`RunConfig`: env, seeds, budget, cadence) and the dict
round trip of every config dataclass (`to_dict`, `from_dict`).

All step counts are per seed; structural values decide the compiled program and nothing
mutates a config (derived values come from pure functions returning new objects).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class RunConfig:
  """What a training run is, apart from the algorithm: env, seeds, budget and cadence.

  All step counts are env steps *per seed*. Rows of metrics.csv fall on multiples of
  `log_every` (the warm-up counted) and at `total_steps`; evaluations and checkpoints on
  multiples of `eval_every` / `checkpoint_every` and at the end. `total_steps` and
  `log_every` must be multiples of the algorithm's iteration (`steps_per_iter`).
  """

  env: str = "PointGoal2"
  """Env name for `envs.make` (or fake:PointMass / fake:Bandit, the tests' tiny envs)."""
  seeds: int = 1
  """Runs vmapped in one program; run i uses seed `seed + i`."""
  seed: int = 0
  """Seed of the first run."""
  total_steps: int = 200_000
  """Env steps per seed (for SGAWP: task and safety envs together)."""
  log_every: int = 16_000
  """Env steps per metrics row (one jitted chunk of iterations between rows)."""
  eval_every: int = 32_000
  """Env steps between deterministic evaluations (a multiple of log_every)."""
  eval_episodes: int = 20
  """Evaluation episodes per seed and policy (run as parallel envs)."""
  checkpoint_every: int = 64_000
  """Env steps between orbax checkpoints (a multiple of log_every); one at the end too."""
  max_to_keep: int = 2
  """Checkpoints kept."""
  episode_length: int | None = None
  """Override of the env's episode length (None: the env's own, 1000)."""
  scene: str | None = None
  """`mjx` (the project's scene), `original` (Safety-Gym's own, C-MuJoCo backend only) or
  None: the env's default (`envs.registry.default_scene`: `mjx` for every family today)."""

  def validate(self, steps_per_iter: int | None = None) -> None:
    for name in ("seeds", "total_steps", "log_every", "eval_every", "eval_episodes",
                 "checkpoint_every", "max_to_keep"):
      if getattr(self, name) <= 0:
        raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
    if self.seed < 0:
      raise ValueError(f"seed must be >= 0, got {self.seed}")
    if self.scene not in (None, "mjx", "original"):
      raise ValueError(f"scene must be 'mjx', 'original' or None, got {self.scene!r}")
    if self.episode_length is not None and self.episode_length <= 0:
      raise ValueError(f"episode_length must be positive, got {self.episode_length}")
    for name in ("eval_every", "checkpoint_every"):
      if getattr(self, name) % self.log_every:
        raise ValueError(f"{name} ({getattr(self, name)}) must be a multiple of log_every "
                         f"({self.log_every})")
    if steps_per_iter is not None:
      for name in ("log_every", "total_steps"):
        v = getattr(self, name)
        if v % steps_per_iter:
          lo = v - v % steps_per_iter
          near = f"{lo} or {lo + steps_per_iter}" if lo else f"{steps_per_iter}"
          raise ValueError(
              f"{name} ({v}) must be a multiple of the algorithm's iteration of "
              f"{steps_per_iter} env steps, e.g. {near}")

  @property
  def seed_list(self) -> list[int]:
    return [self.seed + i for i in range(self.seeds)]


def to_dict(cfg: Any) -> dict[str, Any]:
  """JSON-ready dict of a (nested) config dataclass."""
  return dataclasses.asdict(cfg)


def from_dict(cls: type, d: dict[str, Any]) -> Any:
  """Inverse of `to_dict` for nested frozen dataclasses: lists become tuples again and
  nested dicts become their field's dataclass. Unknown keys raise ValueError."""
  import typing
  hints = typing.get_type_hints(cls)
  names = {f.name for f in dataclasses.fields(cls)}
  unknown = sorted(set(d) - names)
  if unknown:
    raise ValueError(f"{cls.__name__} has no field(s) {unknown}")
  kw = {}
  for k, v in d.items():
    t = hints[k]
    if dataclasses.is_dataclass(t) and isinstance(v, dict):
      v = from_dict(t, v)
    elif isinstance(v, list):
      v = tuple(v)
    kw[k] = v
  return cls(**kw)


def check_numbers(cfg: Any, where: str = "") -> None:
  """ValueError naming the field for a NaN or infinite number anywhere in a (nested)
  config, or a learning rate (a field named `lr` or `*_lr`) that is not positive.

  Range checks of single fields live in each config's `validate`; this one covers every
  number, so that a comparison written `x <= 0` (which NaN passes) cannot let one through.
  """
  import math  # pylint: disable=g-import-not-at-top
  if not dataclasses.is_dataclass(cfg):
    return
  for f in dataclasses.fields(cfg):
    v, name = getattr(cfg, f.name), f"{where}{f.name}"
    if dataclasses.is_dataclass(v):
      check_numbers(v, name + ".")
      continue
    values = v if isinstance(v, (tuple, list)) else (v,)
    for x in values:
      if isinstance(x, bool) or not isinstance(x, (int, float)):
        continue
      if not math.isfinite(x):
        raise ValueError(f"{name} must be a finite number, got {v}")
      if (f.name == "lr" or f.name.endswith("_lr")) and not x > 0:
        raise ValueError(f"{name} (a learning rate) must be positive, got {v}")
