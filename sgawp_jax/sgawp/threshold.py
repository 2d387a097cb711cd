"""Three-point estimation of the task-performance threshold (Algorithm 3, Section 2.4).

Each safety-policy env tracks the minimum *step* reward of its running episode. Every
K finished episodes the threshold becomes `(min + 4 * mean + max) / 6` of those K minima
(the PERT beta estimate: pessimistic, most probable, optimistic). A safety-policy
transition enters the buffer only when its reward `r_t >= threshold` (Algorithm 2, line 9).

Choice for the first K episodes: the threshold starts at `-inf`, so every safety
transition is kept until K episode minima exist. An arbitrary finite start would either
drop good data or be meaningless, and the paper gives no initial value.
With vectorised envs many episodes end on the same step (all at the time limit). The
original tracker (`all_episodes=False`) counts only as many as the K-list has room for:
with 16 envs ending together and K = 8 half are never counted, and the threshold moves
once per 16 episodes. `all_episodes=True` keeps a list of K + N - 1 slots, so
every episode that ends enters the estimate (a step that completes the K-list may bring
more than K: all of them are used, then the list empties).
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


def masked_three_point(x: jax.Array, valid: jax.Array) -> jax.Array:
  """`(min + 4 * mean + max) / 6` over the entries of `x [L]` where `valid [L]` (>= 1)."""
  n = jnp.maximum(valid.sum(), 1).astype(jnp.float32)
  lo = jnp.min(jnp.where(valid, x, jnp.inf))
  hi = jnp.max(jnp.where(valid, x, -jnp.inf))
  # Sum of the valid entries only: 0 * (-inf) would give NaN.
  mean = jnp.sum(jnp.where(valid, x, 0.0)) / n
  return (lo + 4.0 * mean + hi) / 6.0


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
  # Static: K, and whether episodes beyond the K-th in one step count (then `pending`
  # has K + N - 1 slots). k = 0 marks the original tracker, whose K is len(pending).
  k: int = struct.field(pytree_node=False, default=0)


def init(num_envs: int, k_episodes: int, all_episodes: bool = False) -> ThresholdState:
  if num_envs <= 0 or k_episodes <= 0:
    raise ValueError(f"num_envs and k_episodes must be positive, got {num_envs}, {k_episodes}")
  slots = k_episodes + num_envs - 1 if all_episodes else k_episodes
  return ThresholdState(
      value=jnp.full((), -jnp.inf, jnp.float32),
      episode_min=jnp.full((num_envs,), jnp.inf, jnp.float32),
      pending=jnp.zeros((slots,), jnp.float32),
      count=jnp.zeros((), jnp.int32), updates=jnp.zeros((), jnp.int32),
      k=k_episodes if all_episodes else 0)


def keep_mask(state: ThresholdState, reward: jax.Array) -> jax.Array:
  """`[N]` bool: which safety transitions pass the filter `r_t >= threshold`."""
  return reward >= state.value


def observe(state: ThresholdState, reward: jax.Array, done: jax.Array) -> ThresholdState:
  """Folds one vectorised step into the tracker.

  Args:
    reward: `[N]` env step rewards (the last step of an episode where `done`).
    done: `[N]` bool episode ended on this step (terminated or truncated).
  """
  if state.k:
    return _observe_all(state, reward, done)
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


def _observe_all(state: ThresholdState, reward: jax.Array, done: jax.Array) -> ThresholdState:
  """`observe` counting every finished episode: fewer than K are pending before a step
  and at most N finish in it, so K + N - 1 slots always suffice and nothing is dropped."""
  ep_min = jnp.minimum(state.episode_min, reward)
  rank = jnp.cumsum(done.astype(jnp.int32)) - 1
  slot = jnp.where(done, state.count + rank, state.pending.shape[0])  # not done: dropped
  pending = state.pending.at[slot].set(ep_min, mode="drop")
  total = state.count + done.sum(dtype=jnp.int32)
  full = total >= state.k
  valid = jnp.arange(pending.shape[0]) < total
  value = jnp.where(full, masked_three_point(pending, valid), state.value)
  return state.replace(
      value=value, episode_min=jnp.where(done, jnp.inf, ep_min), pending=pending,
      count=jnp.where(full, 0, total), updates=state.updates + full.astype(jnp.int32))
