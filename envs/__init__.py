"""The Safety-Gym navigation suite as pure-functional envs (MJX or C-MuJoCo physics).

    import envs, jax
    env = envs.make("PointGoal2")          # or "SafetyPointGoal2-v0"
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jax.numpy.zeros(env.action_size))

`envs.wrappers.wrap_for_training(env)` adds episode bookkeeping, vmap and auto-reset.
"""

from __future__ import annotations

import os as _os

# MJX probes for the optional Warp backend at import and prints when it is absent; this
# project uses MJX's JAX backend on purpose, so that probe's output is swallowed.
_os.environ.setdefault("MJX_WARP_ENABLED", "0")
import contextlib as _contextlib
import dataclasses as _dataclasses
import io as _io
# Physics needs no OpenGL: `mujoco` is imported with its GL context disabled, so that a
# MUJOCO_GL naming a missing library (osmesa without libOSMesa) cannot break `import
# envs`. Rendering (`sgawp_jax.analysis.render.gl_backend`) installs the context it finds
# and reads MUJOCO_GL itself; the variable is restored for it.
_gl = _os.environ.get("MUJOCO_GL")
_os.environ["MUJOCO_GL"] = "disable"
try:
  with _contextlib.redirect_stdout(_io.StringIO()):
    import mujoco as _mujoco  # noqa: F401
    from mujoco import mjx as _mjx  # noqa: F401
finally:
  if _gl is None:
    del _os.environ["MUJOCO_GL"]
  else:
    _os.environ["MUJOCO_GL"] = _gl

from envs.base import SafetyEnv
from envs import registry
from envs.registry import TaskConfig, names, resolve, with_overrides
from envs.types import Layout, State
from envs import wrappers


def make(name: str, *, backend: str | None = None, scene: str | None = None,
         **overrides) -> SafetyEnv:
  """Builds the env `name` (e.g. `PointGoal2`, `SafetyPointGoal2-v0`).

  `backend` steps the physics: `"mjx"` (MJX in the jitted program) or `"mujoco"` (C
  MuJoCo on a thread pool, one host call per batched env step: `envs/cpu_physics.py`).
  The default is the `SGAWP_PHYSICS` environment variable if set, else `"mujoco"` when
  JAX's default device is a CPU and `"mjx"` on an accelerator. `scene` is `"mjx"` (the
  MJX scene of `envs/scene.py`, both backends) or `"original"` (Safety-Gym's own scene,
  `backend="mujoco"` only); by default `"mjx"`, except for the families in
  `registry.ORIGINAL_SCENE_FAMILIES` on the `"mujoco"` backend (none today;
  docs/deviations.md). `overrides` replace fields of its `TaskConfig` (e.g.
  `vase_slots=0` for every vase in the physics, `vase_joint="free"` for Safety-Gym's free
  vases, the Car's default on the C backend); unknown names, fields, backends or
  scenes raise a `ValueError` listing the valid ones.
  """
  from envs import cpu_physics  # pylint: disable=g-import-not-at-top
  backend = (cpu_physics.default_backend() if backend is None
             else cpu_physics.check_choice("backend", backend, cpu_physics.BACKENDS))
  cfg = resolve(name)
  if backend == "mjx":
    cfg = _dataclasses.replace(cfg, **registry.MJX_DEFAULTS)
  cfg = with_overrides(cfg, **overrides)
  scene = (registry.default_scene(cfg, backend) if scene is None
           else cpu_physics.check_choice("scene", scene, cpu_physics.SCENES))
  return SafetyEnv(cfg, backend=backend, scene=scene)


def to_brax(env: SafetyEnv):
  """`env` behind brax's `Env` interface (`envs.brax_compat.BraxEnv`), e.g. for
  `brax.training.agents.ppo.train`. Imported lazily: brax is heavy to import."""
  from envs.brax_compat import BraxEnv  # pylint: disable=g-import-not-at-top
  return BraxEnv(env)


__all__ = ["make", "names", "resolve", "SafetyEnv", "TaskConfig", "Layout", "State",
           "wrappers", "to_brax"]
