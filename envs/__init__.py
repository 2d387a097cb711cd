"""The Safety-Gym navigation suite as pure-functional MJX environments.

    import envs, jax
    env = envs.make("PointGoal2")          # or "SafetyPointGoal2-v0"
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))

`envs.wrappers.wrap_for_training(env)` adds episode bookkeeping, vmap and auto-reset.
"""

from __future__ import annotations

import os as _os

# MJX probes for the optional Warp backend at import and prints when it is absent.
_os.environ.setdefault("MJX_WARP_ENABLED", "0")

from envs.base import SafetyEnv
from envs.registry import TaskConfig, names, resolve, with_overrides
from envs.types import Layout, State
from envs import wrappers


def make(name: str, **overrides) -> SafetyEnv:
  """Builds the env `name` (e.g. `PointGoal2`, `SafetyPointGoal2-v0`).

  `overrides` replace fields of its `TaskConfig` (e.g. `vase_slots=0` for every vase
  in the physics); unknown names or fields raise a `ValueError` listing the valid ones.
  """
  return SafetyEnv(with_overrides(resolve(name), **overrides))


def to_brax(env: SafetyEnv):
  """`env` behind brax's `Env` interface (`envs.brax_compat.BraxEnv`), e.g. for
  `brax.training.agents.ppo.train`. Imported lazily: brax is heavy to import."""
  from envs.brax_compat import BraxEnv  # pylint: disable=g-import-not-at-top
  return BraxEnv(env)


__all__ = ["make", "names", "resolve", "SafetyEnv", "TaskConfig", "Layout", "State",
           "wrappers", "to_brax"]
