"""Shared fixtures for the env tests: one compile per (env, function) for the whole test run.

MJX compiles dominate the env tests (5-25 s per env and function on this CPU), so every
test gets its jitted functions from the run-wide `envcache` (scope "package": the tests folder
is no package, so the fixture lives for the whole run):

- `envcache.get(name, **overrides)` -> `Compiled` with the env and jitted `reset`,
  `reset_to`, `step` (unbatched);
- `envcache.wrapped(name, episode_length, **overrides)` -> `Compiled` of
  `envs.wrappers.wrap_for_training(env, episode_length)` (batched, auto-reset).

Every cached jitted function is wrapped in `chex.assert_max_traces(n=1)` under a unique
name, so any retrace anywhere in the suite fails the test that caused it.

Env families: a test that takes `env_name` declares its candidates with
`@pytest.mark.envs(*names)`. By default only the first candidate of each robot runs
(list a cheap one first; a family lists Car or Doggo envs only where it is worth their
compile time); `pytest --all-envs` runs them all.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable

# A persistent XLA cache per xdist worker (and the subprocesses its tests start): a
# program compiled by one test is loaded, not compiled, by the next test of that worker.
# One directory per worker, because two workers writing the same entry at once aborted a
# worker in jax's cache write. It lives in the checkout (gitignored): a fresh clone starts
# cold.
_XLA_CACHE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".pytest_cache",
                          "xla", os.environ.get("PYTEST_XDIST_WORKER", "main"))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.normpath(_XLA_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("SGAWP_COMPILE_CACHE", os.environ["JAX_COMPILATION_CACHE_DIR"])
# The suite compiles far more than it runs (tiny sizes, short rollouts), and on a clean
# clone (CI) every program is compiled: XLA:CPU's LLVM optimisation was most of the cold
# suite's 19 minutes. Level 0 keeps XLA's own (HLO) passes and the program's semantics;
# it only generates less optimised machine code. Training and the benchmarks never set it.
# Subprocesses the tests start inherit it (tests/test_devices.py appends to it).
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                             " --xla_backend_optimization_level=0").strip()

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import cpu_physics
from envs.types import Layout

# These tests cover the MJX backend, its internals included: pin it (on a CPU the default
# would be C MuJoCo). tests/test_mujoco_backend.py names its backend explicitly.
os.environ.setdefault("SGAWP_PHYSICS", "mjx")

SHORT_EPISODE = 50  # episode length of the shared wrapped envs (one compile per env)
NUM_ENVS = 8  # their batch size (another size would retrace)
FAR = 40.0  # where hand-made layouts park objects a test does not use (beyond lidar range)


def pytest_addoption(parser):
  parser.addoption("--all-envs", action="store_true", default=False,
                   help="run every env of each env-parametrised test family, not just "
                        "the first (cheapest) one")


def pytest_configure(config):
  config.addinivalue_line("markers", "envs(*names): candidate envs of an env-parametrised "
                          "test; the first of each robot runs by default, all with "
                          "--all-envs")


# The costliest test files first (seconds of their tests, cold cache, quiet 2-core machine,
# 2026-12-15, rounded): `--dist loadfile` hands out whole files in this order, so the two
# workers finish together instead of one of them starting a 3-minute file last. xdist's
# own reorder (by test count, off in pyproject's addopts) put the 80 cheap env-contract
# tests first and these late.
HEAVY_FIRST = ("test_loop.py", "test_fidelity.py", "test_env_contract.py", "test_devices.py",
               "test_sweep.py", "test_physics.py", "test_rewards_costs.py",
               "test_mujoco_backend.py", "test_onpolicy.py", "test_offpolicy.py",
               "test_robot_doggo.py", "test_sgawp_safe.py")


_RANK = {name: i for i, name in enumerate(HEAVY_FIRST)}


def pytest_collection_modifyitems(config, items):
  items.sort(key=lambda item: _RANK.get(os.path.basename(str(item.fspath)), len(_RANK)))


def pytest_generate_tests(metafunc):
  if "env_name" not in metafunc.fixturenames:
    return
  marker = metafunc.definition.get_closest_marker("envs")
  candidates = list(marker.args) if marker else envs.names()
  if not metafunc.config.getoption("--all-envs") and not marker:
    candidates = candidates[:1]
  elif not metafunc.config.getoption("--all-envs"):
    first: dict[str, str] = {}
    for name in candidates:
      first.setdefault(envs.resolve(name).robot, name)
    candidates = list(first.values())
  metafunc.parametrize("env_name", candidates)


def _traced_once(fn: Callable, label: str) -> Callable:
  """`fn` under `chex.assert_max_traces(n=1)`; `label` makes the trace counter unique."""

  def traced(*args):
    return fn(*args)

  traced.__name__ = label
  return chex.assert_max_traces(traced, n=1)


@dataclasses.dataclass
class Compiled:
  env: Any
  reset: Callable
  reset_to: Callable
  step: Callable


class EnvCache:
  """Builds each env and its jitted functions once per test run."""

  def __init__(self):
    self._envs: dict[tuple, Any] = {}
    self._compiled: dict[tuple, Compiled] = {}

  @staticmethod
  def _key(name: str, overrides: dict) -> tuple:
    # `backend=` naming the default backend builds the same env: one key (and one compile)
    # for both spellings.
    if overrides.get("backend") == cpu_physics.default_backend():
      overrides = {k: v for k, v in overrides.items() if k != "backend"}
    return (name,) + tuple(sorted(overrides.items()))

  def env(self, name: str, **overrides) -> envs.SafetyEnv:
    key = self._key(name, overrides)
    if key not in self._envs:
      self._envs[key] = envs.make(name, **overrides)
    return self._envs[key]

  def _build(self, key: tuple, env: Any) -> Compiled:
    if key not in self._compiled:
      label = "_".join(str(k) for k in key).replace(".", "p").replace("-", "m")
      self._compiled[key] = Compiled(
          env=env,
          reset=jax.jit(_traced_once(env.reset, f"reset_{label}")),
          reset_to=jax.jit(_traced_once(env.reset_to, f"reset_to_{label}")),
          step=jax.jit(_traced_once(env.step, f"step_{label}")))
    return self._compiled[key]

  def get(self, name: str, **overrides) -> Compiled:
    """Unbatched jitted `reset`, `reset_to`, `step` of `envs.make(name, **overrides)`."""
    key = ("single",) + self._key(name, overrides)
    return self._build(key, self.env(name, **overrides))

  def wrapped(self, name: str, episode_length: int, **overrides) -> Compiled:
    """Jitted functions of `wrap_for_training(env, episode_length)` (batched)."""
    key = ("wrapped", episode_length) + self._key(name, overrides)
    env = self.env(name, **overrides)
    if key not in self._compiled:
      return self._build(key, envs.wrappers.wrap_for_training(env, episode_length))
    return self._compiled[key]


_CACHE = EnvCache()


@pytest.fixture(scope="package")
def envcache() -> EnvCache:
  return _CACHE


def make_layout(env: envs.SafetyEnv, *, robot_xy=(0.0, 0.0), robot_yaw=0.0,
                **groups) -> Layout:
  """A hand-placed `Layout` for `env.reset_to`.

  `groups` maps a `Layout` field (`goal_xy`, `hazards_xy`, `vases_xy`, `vases_yaw`,
  `buttons_xy`, `box_xy`, `goal_button`, ...) to values for the *first* entries of that
  group; every other object is parked far away (`FAR`, outside lidar range), each at its
  own spot so nothing overlaps.
  """
  shapes = jax.eval_shape(env.sample_layout, jax.random.PRNGKey(0))[0]
  fields: dict[str, jax.Array] = {}
  for i, f in enumerate(dataclasses.fields(Layout)):
    shape = getattr(shapes, f.name).shape
    if f.name == "robot_xy":
      value = np.asarray(robot_xy, np.float32)
    elif f.name == "robot_yaw":
      value = np.asarray(robot_yaw, np.float32)
    elif f.name == "goal_button":
      value = np.asarray(groups.pop("goal_button", 0), np.int32)
    else:
      value = np.zeros(shape, np.float32)
      if f.name.endswith("_xy") and shape[0]:
        value[:, 0] = FAR + 3.0 * np.arange(shape[0])
        value[:, 1] = FAR + 3.0 * i
      given = groups.pop(f.name, None)
      if given is not None:
        given = np.asarray(given, np.float32).reshape((-1,) + shape[1:])
        assert given.shape[0] <= shape[0], (f.name, given.shape, shape)
        value[:given.shape[0]] = given
    fields[f.name] = jnp.asarray(value)
  assert not groups, f"unknown layout fields {sorted(groups)}"
  return Layout(**fields)


def float_leaves_finite(tree) -> bool:
  """All floating-point leaves of `tree` are finite."""
  # On the host: an eager device op per leaf shape would compile a program for each.
  leaves = [np.asarray(x) for x in jax.tree.leaves(jax.device_get(tree))
            if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)]
  return all(bool(np.all(np.isfinite(x))) for x in leaves)


def lidar_slice(env, obs, group: str) -> np.ndarray:
  lo, hi = env.observation_layout()[f"{group}_lidar"]
  return np.asarray(obs[..., lo:hi])
