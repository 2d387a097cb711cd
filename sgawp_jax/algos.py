"""The algorithms `sgawp train --algo NAME` knows: name -> config class, default config and
constructor. Every entry implements the contract in `sgawp_jax.algorithm`.

    sgawp                SGAWP (task + conservative safety learner; `--combo` picks the pair)
    ppo, ppo-lag         PPO, and PPO with a Lagrange multiplier on a cost value
    trpo, trpo-lag       TRPO, and TRPO-Lag
    sac, sac-lag         SAC, and SAC with a cost critic and a multiplier
    ddpg, ddpg-lag       DDPG, and DDPG-Lag

Modules are imported when an entry is used, so `sgawp --help` stays fast.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class AlgoSpec:
  """One registry entry: `default()` gives its config, `build(env, cfg, ...)` the algorithm."""

  name: str
  module: str
  cls: str
  config_cls: str
  defaults: dict[str, Any]
  doc: str

  def _get(self, attr: str) -> Any:
    return getattr(importlib.import_module(self.module), attr)

  @property
  def config_type(self) -> type:
    return self._get(self.config_cls)

  def default(self) -> Any:
    """The entry's default config (its class's defaults plus this entry's overrides)."""
    cfg = self.config_type()
    over = {k: v(cfg) if callable(v) else v for k, v in self.defaults.items()}
    return dataclasses.replace(cfg, **over)

  def build(self, env: Any, config: Any, *, episode_length: int | None,
            eval_episodes: int) -> Any:
    config.validate()
    return self._get(self.cls)(env, config, episode_length=episode_length,
                               eval_episodes=eval_episodes)


def _learner(algo: str, **fields: Any) -> Callable[[Any], Any]:
  return lambda cfg: dataclasses.replace(cfg.learner, algo=algo, **fields)


_ON, _OFF = "sgawp_jax.agents", "sgawp_jax.agents.offpolicy"
ALGOS: dict[str, AlgoSpec] = {s.name: s for s in [
    AlgoSpec("sgawp", "sgawp_jax.sgawp", "SGAWP", "SGAWPConfig", {},
             "SGAWP: task learner + conservative safety learner, shared buffer"),
    AlgoSpec("ppo", f"{_ON}.ppo", "PPO", "PPOConfig", {"lagrangian": False}, "PPO"),
    AlgoSpec("ppo-lag", f"{_ON}.ppo", "PPO", "PPOConfig", {"lagrangian": True},
             "PPO with a Lagrange multiplier on the cost advantage"),
    AlgoSpec("trpo", f"{_ON}.trpo", "TRPO", "TRPOConfig", {"lagrangian": False}, "TRPO"),
    AlgoSpec("trpo-lag", f"{_ON}.trpo", "TRPO", "TRPOConfig", {"lagrangian": True},
             "TRPO with a Lagrange multiplier on the cost advantage"),
    AlgoSpec("sac", _OFF, "OffPolicy", "OffPolicyConfig",
             {"learner": _learner("sac"), "lagrangian": False}, "SAC"),
    AlgoSpec("sac-lag", _OFF, "OffPolicy", "OffPolicyConfig",
             {"learner": _learner("sac", pessimistic_cost=True), "lagrangian": True},
             "SAC with a cost critic and a Lagrange multiplier"),
    AlgoSpec("ddpg", _OFF, "OffPolicy", "OffPolicyConfig",
             {"learner": _learner("ddpg"), "lagrangian": False}, "DDPG"),
    AlgoSpec("ddpg-lag", _OFF, "OffPolicy", "OffPolicyConfig",
             {"learner": _learner("ddpg", pessimistic_cost=True), "lagrangian": True},
             "DDPG with a cost critic and a Lagrange multiplier"),
]}


def names() -> list[str]:
  return list(ALGOS)


def get(name: str) -> AlgoSpec:
  """The entry for `name`; ValueError naming the valid choices."""
  if name not in ALGOS:
    raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGOS)}")
  spec = ALGOS[name]
  try:
    importlib.import_module(spec.module)
  except ModuleNotFoundError as e:
    raise ValueError(f"algorithm {name!r} is not available in this install ({e})") from e
  return spec
