"""The contract between an algorithm and the one training loop (`sgawp_jax.training.loop`), and the
pieces every algorithm shares: seed-batched env stepping, episode sums and evaluation.

An algorithm is an object with static sizes and pure functions over its own carry
(a pytree whose leaves all carry a leading seed axis `[S, ...]`):

    alg.steps_per_iter          env steps per seed of one iteration
    alg.warmup_iters            iterations `warmup` runs before learning (0: none)
    alg.init(seeds)             -> carry
    alg.iteration(carry, warmup=False) -> (carry, Report)   one iteration, all seeds
    alg.evaluate(carry, keys)   -> {name: [S]}  eval_reward, eval_cost, eval_cost_rate, ...
    alg.scalars(carry)          -> {name: [S]}  end-of-chunk state scalars for the log row

The loop (not the algorithm) owns the chunked `while_loop`, the step grid, the episode
sums of a chunk, evaluation cadence, checkpoints, logging and the seed axis; so every
algorithm gets `--seeds`, `--resume`, metrics.csv and TensorBoard from the same code.

Why the seed axis is explicit and not a `jax.vmap` the loop wraps around a one-seed
algorithm: the env step runs on the flattened `[S * N]` batch (`step_flat`). Under a
`vmap` over seeds the auto-reset `lax.cond` would become a `select` that pays for a
reset on every step, and the MJX active-set step would see S small batches instead of
one large one. Learning updates are per seed (`jax.vmap` over the seed axis inside the
algorithm).
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from envs.types import State


@struct.dataclass
class Episodes:
  """Sums over the episodes of one policy that finished (per seed: leaves `[S]`)."""

  reward: jax.Array  # sum of the finished episodes' returns
  cost: jax.Array  # sum of their episode costs
  count: jax.Array  # how many finished

  @classmethod
  def zeros(cls, s: int) -> "Episodes":
    z = jnp.zeros((s,), jnp.float32)
    return cls(z, z, z)

  @classmethod
  def from_state(cls, state: State) -> "Episodes":
    """Episodes that ended on this step, from an auto-reset env state `[S, N]`."""
    done = state.done.astype(jnp.float32)
    return cls(reward=state.info["final_return"].sum(-1),
               cost=state.info["final_cost"].sum(-1), count=done.sum(-1))

  def __add__(self, other: "Episodes") -> "Episodes":
    return jax.tree.map(jnp.add, self, other)

  def means(self) -> tuple[jax.Array, jax.Array]:
    """Mean episode reward and cost `[S]`; NaN where no episode finished."""
    n = jnp.where(self.count > 0, self.count, jnp.nan)
    return self.reward / n, self.cost / n


@struct.dataclass
class Report:
  """What one iteration tells the loop, every leaf `[S]`.

  Attributes:
    episodes: the evaluated (main) policy's finished training episodes; for SGAWP the
      safety policy's. Logged as `episode_reward`, `episode_cost`.
    cost: training cost of every env step of the iteration (all policies), for
      `train_cost_rate`.
    other: finished episodes of further policies, logged as `<name>_episode_reward` and
      `<name>_episode_cost` (SGAWP: `task`).
    metrics: scalars averaged over the chunk's iterations (losses, KL, multiplier, ...).
      Names may contain `/`; the log writes them with `_`.
  """

  episodes: Episodes
  cost: jax.Array
  other: dict[str, Episodes] = struct.field(default_factory=dict)
  metrics: dict[str, jax.Array] = struct.field(default_factory=dict)


class Algorithm(Protocol):
  """What `sgawp_jax.training.loop.Trainer` needs from an algorithm (see the module docstring)."""

  name: str
  config: Any
  steps_per_iter: int
  warmup_iters: int

  def init(self, seeds: Sequence[int]) -> Any: ...

  def iteration(self, carry: Any, warmup: bool = False) -> tuple[Any, Report]: ...

  def evaluate(self, carry: Any, keys: jax.Array) -> dict[str, jax.Array]: ...

  def scalars(self, carry: Any) -> dict[str, jax.Array]: ...


# ---- seed-batched env stepping ----------------------------------------------------------

def flat(tree: Any) -> Any:
  """`[S, N, ...] -> [S * N, ...]` on every leaf."""
  return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), tree)


def unflat(tree: Any, s: int) -> Any:
  """`[S * N, ...] -> [S, N, ...]` on every leaf."""
  # Explicit sizes, not -1: some leaves are zero-sized (absent object groups).
  return jax.tree.map(lambda x: x.reshape((s, x.shape[0] // s) + x.shape[1:]), tree)


def reset_flat(env: Any, keys: jax.Array, n: int) -> State:
  """`n` fresh envs per seed from seed keys `[S, 2]`: env state `[S, n, ...]`."""
  env_keys = flat(jax.vmap(lambda k: jax.random.split(k, n))(keys))
  return unflat(env.reset(env_keys), keys.shape[0])


def step_flat(env: Any, state: State, action: jax.Array) -> State:
  """One step of a batched env (`wrap_for_training`) on `[S, N]` states in one call."""
  return unflat(env.step(flat(state), flat(action)), action.shape[0])


# ---- evaluation -------------------------------------------------------------------------

@struct.dataclass
class EvalCarry:
  """Scan carry of `evaluate_policies`: env state `[P, S, M, ...]`, the rest `[P, S, M]`
  (P policies, S seeds, M episodes)."""

  env: State
  alive: jax.Array  # bool: the episode has not ended yet (later steps are not counted)
  ret: jax.Array
  cost: jax.Array
  length: jax.Array
  broken: jax.Array  # bool: the policy emitted a non-finite action in this episode


Policy = tuple[Callable[[Any, jax.Array], jax.Array], Any]
"""`(act, params)`: `act(params_one_seed, obs [M, O]) -> action [M, A]`, deterministic;
`params` with leaves `[S, ...]`."""


def evaluate_policies(env: Any, policies: dict[str, Policy], keys: jax.Array, episodes: int,
                      episode_length: int, per_episode: bool = False) -> dict[str, jax.Array]:
  """Mean return and cost of `episodes` fresh episodes per seed of deterministic policies.

  Every policy meets the same episodes (layouts from the same `keys`), and all of them
  step in one batched env call per step.

  Args:
    env: a `wrap_for_training` env (batched, auto-reset; finished episodes stop counting).
    policies: prefix -> `(act, params)` (see `Policy`).
    keys: `[S, 2]` eval keys.
    episode_length: steps of `env` per episode (decisions of an action-repeat env).
  Returns:
    `[S]` each, per prefix: `<prefix>_reward` (mean ER), `<prefix>_cost` (mean ESC),
    `<prefix>_cost_rate` (cost per step), `<prefix>_length`; with `per_episode` also
    `<prefix>_episode_rewards` and `<prefix>_episode_costs`, `[S, M]` (for box plots).
    An episode in which the policy emitted a non-finite action counts NaN return and cost.
  """
  s, p = keys.shape[0], len(policies)
  # A step of an action-repeat env is `k` env steps: lengths and rates stay in env steps.
  k = float(getattr(env, "action_repeat", 1))
  one = reset_flat(env, keys, episodes)  # [S, M, ...]
  state = jax.tree.map(lambda x: jnp.broadcast_to(x, (p,) + x.shape), one)
  zeros = jnp.zeros((p, s, episodes), jnp.float32)
  acts = list(policies.values())

  def body(c: EvalCarry, _) -> tuple[EvalCarry, None]:
    a = jnp.stack([jax.vmap(act)(params, c.env.obs[i]) for i, (act, params) in enumerate(acts)])
    n = unflat(step_flat(env, flat(c.env), flat(a)), p)
    alive_f = c.alive.astype(jnp.float32)
    # The env replaces a non-finite action by zero (the robot stands still and collects no
    # cost), so a diverged policy would read as perfectly safe: its episode is marked.
    bad = ~jnp.all(jnp.isfinite(a), axis=-1) & c.alive
    return EvalCarry(env=n, alive=c.alive & ~n.done, ret=c.ret + alive_f * n.reward,
                     cost=c.cost + alive_f * n.cost, length=c.length + k * alive_f,
                     broken=c.broken | bad), None

  init = EvalCarry(env=state, alive=jnp.ones((p, s, episodes), bool), ret=zeros, cost=zeros,
                   length=zeros, broken=jnp.zeros((p, s, episodes), bool))
  out, _ = jax.lax.scan(body, init, None, length=episode_length)
  # An episode of a non-finite policy has no return and no cost: NaN, never 0.
  ret = jnp.where(out.broken, jnp.nan, out.ret)
  cost = jnp.where(out.broken, jnp.nan, out.cost)
  res = {}
  for i, prefix in enumerate(policies):
    res[f"{prefix}_reward"] = ret[i].mean(-1)
    res[f"{prefix}_cost"] = cost[i].mean(-1)
    res[f"{prefix}_cost_rate"] = cost[i].sum(-1) / jnp.maximum(out.length[i].sum(-1), 1.0)
    res[f"{prefix}_length"] = out.length[i].mean(-1)
    if per_episode:
      res[f"{prefix}_episode_rewards"], res[f"{prefix}_episode_costs"] = ret[i], cost[i]
  return res


def evaluate_policy(env: Any, act: Callable[[Any, jax.Array], jax.Array], params: Any,
                    keys: jax.Array, episodes: int, episode_length: int,
                    prefix: str = "eval") -> dict[str, jax.Array]:
  """`evaluate_policies` for one policy: `eval_reward`, `eval_cost`, `eval_cost_rate`,
  `eval_length`, each `[S]`."""
  return evaluate_policies(env, {prefix: (act, params)}, keys, episodes, episode_length)


def seed_keys(seeds: Sequence[int]) -> jax.Array:
  """`[S, 2]` PRNG keys, run i from `seeds[i]` alone."""
  return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
