"""Three-point estimation of the task-performance threshold (Algorithm 3, Section 2.4).

Each safety-policy env tracks the minimum *step* reward of its running episode. Every
K finished episodes the threshold becomes `(min + 4 * mean + max) / 6` of those K minima
(the PERT beta estimate: pessimistic, most probable, optimistic). A safety-policy
transition enters the buffer only when its reward `r_t >= threshold` (Algorithm 2, line 9).

Choice for the first K episodes: the threshold starts at `-inf`, so every safety
transition is kept until K episode minima exist. An arbitrary finite start would either
drop good data or be meaningless, and the paper gives no initial value.
With vectorised envs many episodes end on the same step (all at the time limit): when
more finish than the K-list has room for, the ones beyond the K-th are not counted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


def three_point_threshold(episode_minima: jax.Array) -> jax.Array:
  """`(min + 4 * mean + max) / 6` of a 1-D array, computed with one `lax.scan`.

  Args:
    episode_minima: `[K]` the minimum step reward of each of K episodes (K >= 1).
  Returns:
    `[]` float32 threshold. Sorting is not needed: only min, mean and max enter.
  """
  x = jnp.asarray(episode_minima, jnp.float32)
  if x.ndim != 1 or x.shape[0] == 0:
    raise ValueError(f"episode_minima must be a non-empty 1-D array, got shape {x.shape}")

  def body(c: dict[str, jax.Array], v: jax.Array) -> tuple[dict[str, jax.Array], None]:
    return dict(lo=jnp.minimum(c["lo"], v), hi=jnp.maximum(c["hi"], v),
                total=c["total"] + v), None

  out, _ = jax.lax.scan(body, dict(lo=x[0], hi=x[0], total=jnp.zeros((), jnp.float32)), x)
  mean = out["total"] / x.shape[0]
  return (out["lo"] + 4.0 * mean + out["hi"]) / 6.0


@struct.dataclass
class ThresholdState:
  """Running episode minima and the K-list, for N envs.

  Attributes:
    value: `[]` the current threshold (`-inf` until the first K episodes are done).
    episode_min: `[N]` minimum step reward so far in each env's running episode.
    pending: `[K]` minima of episodes finished since the last update (first `count` valid).
    count: `[]` int32 valid entries in `pending`.
    updates: `[]` int32 how many times the threshold was estimated.
  """

  value: jax.Array
  episode_min: jax.Array
  pending: jax.Array
  count: jax.Array
  updates: jax.Array


def init(num_envs: int, k_episodes: int) -> ThresholdState:
  if num_envs <= 0 or k_episodes <= 0:
    raise ValueError(f"num_envs and k_episodes must be positive, got {num_envs}, {k_episodes}")
  return ThresholdState(
      value=jnp.full((), -jnp.inf, jnp.float32),
      episode_min=jnp.full((num_envs,), jnp.inf, jnp.float32),
      pending=jnp.zeros((k_episodes,), jnp.float32),
      count=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32))


def keep_mask(state: ThresholdState, reward: jax.Array) -> jax.Array:
  """`[N]` bool: which safety transitions pass the filter `r_t >= threshold`."""
  return reward >= state.value


def observe(state: ThresholdState, reward: jax.Array, done: jax.Array) -> ThresholdState:
  """Folds one vectorised step into the tracker.

  Args:
    reward: `[N]` env step rewards (the last step of an episode where `done`).
    done: `[N]` bool episode ended on this step (terminated or truncated).
  """
  k = state.pending.shape[0]
  ep_min = jnp.minimum(state.episode_min, reward)
  rank = jnp.cumsum(done.astype(jnp.int32)) - 1
  slot = jnp.where(done, state.count + rank, k)  # k (out of range) and beyond are dropped
  pending = state.pending.at[slot].set(ep_min, mode="drop")
  total = state.count + done.sum(dtype=jnp.int32)
  full = total >= k
  value = jnp.where(full, three_point_threshold(pending), state.value)
  return ThresholdState(
      value=value, episode_min=jnp.where(done, jnp.inf, ep_min), pending=pending,
      count=jnp.where(full, 0, total), updates=state.updates + full.astype(jnp.int32))
