"""Off-policy learners with a common pure interface.

Each module provides `init(key, spec, config) -> State`, `update(state, batch, key) ->
(state, metrics)` and `act(state, obs, key, deterministic) -> action`. `get(name)` picks
one by name.
"""

from __future__ import annotations

from types import ModuleType

from sgawp_jax.learners import ddpg, sac
from sgawp_jax.learners.common import Spec, soft_update, td_target

_LEARNERS: dict[str, ModuleType] = {"sac": sac, "ddpg": ddpg}


def get(name: str) -> ModuleType:
  """The learner module for `sac` or `ddpg`; ValueError otherwise."""
  if name not in _LEARNERS:
    raise ValueError(f"unknown learner {name!r}; choose one of {sorted(_LEARNERS)}")
  return _LEARNERS[name]


__all__ = ["Spec", "ddpg", "get", "sac", "soft_update", "td_target"]
