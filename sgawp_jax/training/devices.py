"""Device placement of a training run: one mesh axis over the devices, the seed axis or
the env batch sharded on it, and the env step under `shard_map`.

    placement = devices.Placement.build(trainer_alg, seeds=S, devices=None)  # all devices
    state = placement.put(state)            # NamedSharding per leaf of a TrainState

The rule (`Placement.specs`), for a `TrainState` whose `alg` leaves are `[S, ...]` and
whose env-state leaves (anything under an attribute named `env`) are `[S, N, ...]`:

- `seed` mode, when D devices divide S: every `[S, ...]` leaf is split on its seed axis.
  Seeds are independent, so nothing but the row scalars crosses devices.
- `env` mode, when D does not divide S but divides N: env-state leaves are split on
  their env axis N; learner states and buffers stay replicated (each device computes the
  same update; the batch-mean gradients are all-reduced by XLA). This is the S=1,
  many-envs case (PPO with 64k envs on 8 GPUs).
- otherwise a `ValueError` naming the sizes.

Why the env step runs under `shard_map` and is not left to XLA's SPMD partitioner: the
step is full of batch-wide control flow: the auto-reset `lax.cond(any(done))`, the MJX
solver's `while_loop` (vmapped: it runs while *any* env has not converged) and the
active-set step's loop over near envs. Partitioned by XLA each of those predicates is an
all-reduce inside the physics loop, every solver iteration. Under `shard_map` every
device decides on its own envs; the results are the same (each env draws its reset key
from its own `info["rng"]`, and selects pick per env), only the loops may run a
different number of no-op iterations.

On one device the mesh has one device and nothing is split; `Trainer(devices=None)`
(the default) does not build a `Placement` at all.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from envs.wrappers import Wrapper

AXIS = "batch"  # the one mesh axis


def available(devices: int | None = None) -> list[Any]:
  """The first `devices` of `jax.devices()` (all processes' devices after
  `jax.distributed.initialize`); all of them for None. ValueError if too many."""
  devs = jax.devices()
  n = len(devs) if devices is None else int(devices)
  if not 1 <= n <= len(devs):
    raise ValueError(f"--devices {n}: this process sees {len(devs)} device(s) "
                     f"({devs[0].platform}); on a CPU, XLA_FLAGS="
                     f"--xla_force_host_platform_device_count=N gives N host devices")
  return devs[:n]


def count(devices: int | None = None) -> int | None:
  """What `Trainer(devices=...)` gets from the `--devices` flag: the device count, or None
  when that is one device (then the run is exactly the unsharded program)."""
  n = len(available(devices))
  return n if n > 1 else None


def make_mesh(devices: int | None = None) -> Mesh:
  """A 1-D mesh (axis `AXIS`) over `available(devices)`."""
  return Mesh(np.array(available(devices)), (AXIS,))


def _under_env(path: tuple[Any, ...]) -> bool:
  """True for a leaf below an attribute or key named `env` (the algorithms' env state)."""
  for k in path:
    name = getattr(k, "name", getattr(k, "key", None))
    if name == "env":
      return True
  return False


def env_batch(abstract_alg: Any) -> int:
  """N, the env batch per seed: axis 1 of the env-state leaves (0 if there are none)."""
  sizes = {x.shape[1] for p, x in jax.tree_util.tree_flatten_with_path(abstract_alg)[0]
           if _under_env(p) and x.ndim >= 2}
  if len(sizes) > 1:
    raise ValueError(f"env-state leaves disagree on the env axis: {sorted(sizes)}")
  return sizes.pop() if sizes else 0


def choose_mode(seeds: int, n: int, d: int) -> str:
  """`seed`, `env` (see the module docstring) or ValueError."""
  if seeds % d == 0:
    return "seed"
  if n and n % d == 0:
    return "env"
  raise ValueError(f"{d} devices divide neither the {seeds} seeds nor the {n} envs per "
                   f"seed; pick --devices that divides one of them")


@dataclasses.dataclass(frozen=True)
class Placement:
  """A mesh, the sharding mode and the leaf rules for one run's `TrainState`."""

  mesh: Mesh
  mode: str  # "seed" | "env"
  seeds: int

  @classmethod
  def build(cls, abstract_alg: Any, seeds: int, devices: int | None = None) -> "Placement":
    """From the algorithm's abstract carry (`jax.eval_shape` of `alg.init`)."""
    mesh = make_mesh(devices)
    return cls(mesh, choose_mode(seeds, env_batch(abstract_alg), mesh.size), seeds)

  @property
  def size(self) -> int:
    return self.mesh.size

  def spec(self, path: tuple[Any, ...], x: Any) -> P:
    """The `PartitionSpec` of one `TrainState` leaf (`path` from `tree_flatten_with_path`)."""
    names = [getattr(k, "name", None) for k in path]
    if self.mode == "seed":
      seeded = names[:1] in (["alg"], ["train_cost"])  # `iteration` is a replicated scalar
      return P(AXIS) if seeded and x.ndim >= 1 else P()
    return P(None, AXIS) if _under_env(path) and x.ndim >= 2 else P()

  def shardings(self, tree: Any) -> Any:
    """`NamedSharding` per leaf of a `TrainState` (arrays or `ShapeDtypeStruct`s)."""
    return jax.tree_util.tree_map_with_path(
        lambda p, x: NamedSharding(self.mesh, self.spec(p, x)), tree)

  def replicated(self) -> NamedSharding:
    return NamedSharding(self.mesh, P())

  def put(self, state: Any) -> Any:
    """`state` placed by `shardings` (e.g. a restored checkpoint, on one device)."""
    return jax.device_put(state, self.shardings(state))

  def constrain(self, state: Any) -> Any:
    """Inside a jitted program: pin `state` to its shardings (the programs' outputs)."""
    return jax.lax.with_sharding_constraint(state, self.shardings(state))

  def gather(self, tree: Any) -> Any:
    """Inside a jitted program: every leaf replicated (row scalars, eval results), so
    the host of every process can read them."""
    return jax.lax.with_sharding_constraint(tree, jax.tree.map(lambda _: self.replicated(),
                                                               tree))

  def wrap_env(self, env: Any) -> "ShardedStep":
    """`env` with its step under `shard_map` (an earlier placement's wrapper replaced)."""
    return ShardedStep(env.env if isinstance(env, ShardedStep) else env, self)


class ShardedStep(Wrapper):
  """A batched env (`wrap_for_training`) whose `step` runs under `shard_map`.

  The step gets a flat batch `[B, ...]` (`step_flat`: B = S * N; evaluation: B = P * S * M).
  It is viewed as `[S, B / S, ...]` and split on the axis the mode shards (seed: 0, env:
  1), so in training every device steps exactly the envs it holds. A batch the mesh does
  not divide steps unsharded (XLA partitions it as it likes).
  """

  def __init__(self, env: Any, placement: Placement):
    super().__init__(env)
    self.placement = placement

  def step(self, state: Any, action: jax.Array) -> Any:
    pl, b = self.placement, action.shape[0]
    s = pl.seeds
    axis = 0 if pl.mode == "seed" else 1
    if pl.size == 1 or b % s or ((s, b // s)[axis] % pl.size):
      return self.env.step(state, action)
    # Explicit sizes, not -1: some leaves are zero-sized (absent object groups).
    split = lambda x: x.reshape((s, b // s) + x.shape[1:])
    merge = lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])
    spec = P(AXIS) if axis == 0 else P(None, AXIS)

    def local(st: Any, a: jax.Array) -> Any:  # leaves [S / D, B / S, ...] or [S, B / SD, ...]
      rows = a.shape[0]
      out = self.env.step(jax.tree.map(merge, st), merge(a))
      return jax.tree.map(lambda x: x.reshape((rows, x.shape[0] // rows) + x.shape[1:]), out)

    # check_vma off: MJX and the C-MuJoCo callback are not written for varying-axis checks;
    # the specs are exact (every output leaf is per env, like the inputs).
    out = jax.shard_map(local, mesh=pl.mesh, in_specs=(spec, spec), out_specs=spec,
                        check_vma=False)(jax.tree.map(split, state), split(action))
    return jax.tree.map(merge, out)


def collectives(hlo_text: str) -> dict[str, int]:
  """Counts of cross-device ops in compiled HLO text (`compiled.as_text()`)."""
  ops = ("all-reduce", "all-gather", "all-to-all", "collective-permute", "reduce-scatter")
  return {op: hlo_text.count(f" {op}(") + hlo_text.count(f" {op}-start(") for op in ops}
