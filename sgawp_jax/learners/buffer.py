"""The replay buffer both policies share: a fixed-capacity, device-resident ring.

Pure functions over a `BufferState` dataclass (the flashbax/optax pattern): `init`,
`add` (with a per-transition keep mask: the SGAWP threshold filter), `sample` (uniform
over the written slots only) and `can_sample`.

Memory per transition with obs size O, action size A and obs dtype of `b` bytes:
`2 * O * b` (obs, next_obs) + `4 * A` (action, float32) + 8 (reward, cost float32)
+ 3 (terminated, truncated bool; policy id int8) bytes. PointGoal2 (O = 60, A = 2,
float32): 499 bytes, so 200,000 transitions take about 100 MB per seed; bfloat16 obs
cut that to 259 bytes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

TASK_POLICY, SAFETY_POLICY = 0, 1


@struct.dataclass
class Transition:
  """A batch of transitions (leading dims `[...]`, usually `[B]`).

  Attributes:
    obs: `[..., O]`. action: `[..., A]` float32. reward: `[...]` float32 env reward.
    cost: `[...]` float32. next_obs: `[..., O]`, the observation the step produced
      (the terminal one where the episode ended, so truncations can bootstrap).
    terminated: `[...]` bool, no bootstrap. truncated: `[...]` bool, time limit.
    policy: `[...]` int8, `TASK_POLICY` (0) or `SAFETY_POLICY` (1).
  """

  obs: jax.Array
  action: jax.Array
  reward: jax.Array
  cost: jax.Array
  next_obs: jax.Array
  terminated: jax.Array
  truncated: jax.Array
  policy: jax.Array


@struct.dataclass
class BufferState:
  """Ring storage `data` (leaves `[C, ...]`), next write slot `insert` and fill `size`."""

  data: Transition
  insert: jax.Array  # [] int32 in [0, C)
  size: jax.Array  # [] int32 in [0, C]

  @property
  def capacity(self) -> int:
    return self.data.reward.shape[0]


def init(capacity: int, obs_size: int, action_size: int,
         obs_dtype: jnp.dtype | str = jnp.float32) -> BufferState:
  """Zero-filled ring of `capacity` transitions."""
  if capacity <= 0 or obs_size <= 0 or action_size <= 0:
    raise ValueError(f"capacity, obs_size and action_size must be positive, got "
                     f"{capacity}, {obs_size}, {action_size}")
  c = capacity
  data = Transition(
      obs=jnp.zeros((c, obs_size), obs_dtype), action=jnp.zeros((c, action_size)),
      reward=jnp.zeros((c,)), cost=jnp.zeros((c,)),
      next_obs=jnp.zeros((c, obs_size), obs_dtype), terminated=jnp.zeros((c,), bool),
      truncated=jnp.zeros((c,), bool), policy=jnp.zeros((c,), jnp.int8))
  return BufferState(data=data, insert=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(state: BufferState, batch: Transition, keep: jax.Array | None = None) -> BufferState:
  """Writes the kept transitions of `batch` (`[B]`, B <= C) in order at the ring head.

  Args:
    batch: leaves `[B, ...]`.
    keep: `[B]` bool; transitions with False are not written (and take no slot).
  """
  b = batch.reward.shape[0]
  if b > state.capacity:
    raise ValueError(f"batch of {b} does not fit a buffer of capacity {state.capacity}")
  keep = jnp.ones((b,), bool) if keep is None else keep
  rank = jnp.cumsum(keep.astype(jnp.int32)) - 1  # kept transitions are packed contiguously
  slot = (state.insert + rank) % state.capacity
  # Dropped ones go to an out-of-range index, which scatter with mode="drop" ignores.
  slot = jnp.where(keep, slot, state.capacity)

  def write(store: jax.Array, new: jax.Array) -> jax.Array:
    return store.at[slot].set(new.astype(store.dtype), mode="drop")

  n = keep.sum(dtype=jnp.int32)
  return BufferState(data=jax.tree.map(write, state.data, batch),
                     insert=(state.insert + n) % state.capacity,
                     size=jnp.minimum(state.size + n, state.capacity))


def can_sample(state: BufferState, batch_size: int = 1) -> jax.Array:
  return state.size >= batch_size


def sample(state: BufferState, key: jax.Array, batch_size: int) -> Transition:
  """Uniform sample with replacement of `batch_size` written transitions.

  Indices come from `randint` over `[0, size)`: slots `[0, size)` are exactly the written
  ones (the ring fills from slot 0 and `size` only grows), so unwritten slots are never
  returned. With an empty buffer it returns slot 0 (zeros); callers check `can_sample`.
  Obs are cast back to float32.
  """
  idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
  out = jax.tree.map(lambda x: x[idx], state.data)
  return out.replace(obs=out.obs.astype(jnp.float32), next_obs=out.next_obs.astype(jnp.float32))


def bytes_per_transition(obs_size: int, action_size: int, obs_dtype: str = "float32") -> int:
  """Storage bytes of one transition (see the module docstring)."""
  b = jnp.dtype(obs_dtype).itemsize
  return 2 * obs_size * b + 4 * action_size + 8 + 3
