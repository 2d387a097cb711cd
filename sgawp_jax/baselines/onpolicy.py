"""Pieces shared by the on-policy baselines (PPO, TRPO and their Lagrangian versions).

- `PolicyNet` / `ValueNet`: 64x64 tanh MLPs; the policy is a Gaussian with a
  state-independent log-std (OmniSafe's `GaussianLearningActor`).
- `NormState`: running mean / variance of the observations, kept in the carry (so it is
  checkpointed with the parameters) and merged with each rollout's batch (Chan et al.).
- `gae`: generalised advantage estimation over a `[T, N]` rollout that bootstraps through
  a time-limit truncation from `V(final_obs)` and stops only at a termination.
- `rollout`: T steps of the `[S, N]` envs inside one `lax.scan`, stepping the flattened
  `[S * N]` batch in one env call (`algorithm.step_flat`).
- `fit_value`: minibatch epochs of MSE regression of a value net on its GAE targets.
- `OnPolicy`: the `algorithm.Algorithm` contract (init / iteration / evaluate / scalars)
  around a subclass's `policy_update` (the PPO or TRPO step), plus the Lagrangian cost
  value, cost GAE and multiplier (`sgawp_jax.learners.lagrange`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs.types import State
from envs.wrappers import wrap_for_training
from sgawp_jax.training import algorithm as alg
from sgawp_jax.learners import lagrange
from sgawp_jax.learners.lagrange import LagrangeConfig


# ---- networks -----------------------------------------------------------------------------

class PolicyNet(nn.Module):
  """`obs [B, O] -> (mean [B, A], log_std [A])`: tanh MLP mean, learned log-std vector."""

  hidden: Sequence[int]
  action_size: int
  init_log_std: float = 0.0

  @nn.compact
  def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    x = obs
    for h in self.hidden:
      x = jnp.tanh(nn.Dense(h, kernel_init=_init(2.0 ** 0.5))(x))
    # A small last layer: the initial policy is close to N(0, std) whatever the obs.
    mean = nn.Dense(self.action_size, kernel_init=_init(0.01))(x)
    log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                         (self.action_size,))
    return mean, log_std


def _init(gain: float) -> nn.initializers.Initializer:
  """Orthogonal init of a Dense kernel `[in, out]` times `gain`, by Gram-Schmidt in plain
  jnp ops.

  Not `nn.initializers.orthogonal`: its QR decomposition (a LAPACK call) inside the jitted,
  seed-vmapped `init` left XLA:CPU waiting forever here with 3 seeds (every thread idle,
  no CPU used). Gram-Schmidt on a Gaussian matrix gives the same distribution of
  orthonormal columns (up to signs, which are random either way).
  """

  def init(key: jax.Array, shape: Sequence[int], dtype=jnp.float32) -> jax.Array:
    rows, cols = shape
    big, small = max(rows, cols), min(rows, cols)
    a = jax.random.normal(key, (big, small), jnp.float32)
    idx = jnp.arange(small)

    def column(j, q):
      v = q[:, j]
      for _ in range(2):  # twice: "twice is enough" for float32 orthogonality
        v = v - q @ ((q.T @ v) * (idx < j))
      return q.at[:, j].set(v / jnp.linalg.norm(v))

    q = jax.lax.fori_loop(0, small, column, a)
    return (gain * (q if rows >= cols else q.T)).astype(dtype)

  return init


class ValueNet(nn.Module):
  """`obs [B, O] -> value [B]` (tanh MLP)."""

  hidden: Sequence[int]

  @nn.compact
  def __call__(self, obs: jax.Array) -> jax.Array:
    x = obs
    for h in self.hidden:
      x = jnp.tanh(nn.Dense(h, kernel_init=_init(2.0 ** 0.5))(x))
    return nn.Dense(1, kernel_init=_init(1.0))(x)[..., 0]


def gaussian_logp(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
  """Log-density of a diagonal Gaussian: `x, mean [B, A]`, `log_std [A]` or `[B, A]` -> `[B]`."""
  z = (x - mean) * jnp.exp(-log_std)
  return jnp.sum(-0.5 * z * z - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def gaussian_kl(mean0: jax.Array, log_std0: jax.Array, mean1: jax.Array,
                log_std1: jax.Array) -> jax.Array:
  """`KL(N(mean0, std0) || N(mean1, std1))` summed over the action axis: `[B, A] -> [B]`."""
  var0, var1 = jnp.exp(2.0 * log_std0), jnp.exp(2.0 * log_std1)
  kl = log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2.0 * var1) - 0.5
  return jnp.sum(kl, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
  """Entropy `[]` of a diagonal Gaussian with log-std `[A]`."""
  return jnp.sum(log_std + 0.5 * jnp.log(2.0 * jnp.pi * jnp.e))


# ---- observation normaliser ---------------------------------------------------------------

@struct.dataclass
class NormState:
  """Running statistics of the observations: `mean [O]`, `var [O]` (population), `count []`."""

  mean: jax.Array
  var: jax.Array
  count: jax.Array


def norm_init(size: int) -> NormState:
  # count 0 with var 1: the first rollout sees raw obs, the first merge gives the batch's stats.
  return NormState(mean=jnp.zeros((size,), jnp.float32), var=jnp.ones((size,), jnp.float32),
                   count=jnp.zeros((), jnp.float32))


def norm_update(state: NormState, x: jax.Array) -> NormState:
  """Merges a batch `x [B, O]` into the running statistics (Chan's parallel formula)."""
  n_b = jnp.asarray(x.shape[0], jnp.float32)
  mean_b, var_b = x.mean(0), x.var(0)
  n = state.count + n_b
  delta = mean_b - state.mean
  mean = state.mean + delta * n_b / n
  m2 = state.var * state.count + var_b * n_b + delta ** 2 * state.count * n_b / n
  return NormState(mean=mean, var=m2 / n, count=n)


def normalize(state: NormState, x: jax.Array, clip: float) -> jax.Array:
  """`(x - mean) / std`, clipped to `[-clip, clip]`; `x [..., O]`."""
  return jnp.clip((x - state.mean) / jnp.sqrt(state.var + 1e-8), -clip, clip)


# ---- GAE ----------------------------------------------------------------------------------

def gae(reward: jax.Array, value: jax.Array, next_value: jax.Array, terminated: jax.Array,
        done: jax.Array, *, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
  """Advantages and value targets of a time-major rollout, all arrays `[T, ...]`.

  `next_value[t]` is the value of the observation step t produced, *before* any
  auto-reset (`V(info["final_obs"])`): at a truncation it bootstraps the cut episode;
  at the last rollout step it bootstraps the unfinished one. Only `terminated` drops the
  bootstrap; `done` (terminated or truncated) stops the recursion into the next episode:

      delta_t = r_t + gamma (1 - term_t) V'_t - V_t
      A_t     = delta_t + gamma lam (1 - done_t) A_{t+1},   A_T = 0
  Returns `(advantages, targets = advantages + value)`.
  """
  delta = reward + gamma * (1.0 - terminated.astype(jnp.float32)) * next_value - value
  cont = gamma * lam * (1.0 - done.astype(jnp.float32))

  def back(a_next: jax.Array, x: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
    d, c = x
    a = d + c * a_next
    return a, a

  _, adv = jax.lax.scan(back, jnp.zeros_like(delta[0]), (delta, cont), reverse=True)
  return adv, adv + value


# ---- rollout ------------------------------------------------------------------------------

@struct.dataclass
class Rollout:
  """One rollout, leaves `[T, N, ...]` per seed (`[S, T, N, ...]` across seeds).

  `obs`/`final_obs` are raw (un-normalised) `[.., O]`; `action` is the unclipped Gaussian
  sample `[.., A]` with its `logp` and the policy `mean` `[.., A]` it came from.
  """

  obs: jax.Array
  action: jax.Array
  logp: jax.Array
  mean: jax.Array
  reward: jax.Array
  cost: jax.Array
  terminated: jax.Array
  done: jax.Array
  final_obs: jax.Array


def full_episodes(state: State, first: jax.Array | None) -> tuple[alg.Episodes, Any]:
  """`Episodes.from_state` without the shortened first episodes of staggered starts.

  `first` `[S, N]` bool: the envs still in a shortened first episode (None: no stagger).
  Their episode, when it ends, is left out of the returns and costs the log and the
  multiplier see. Returns the episodes and the updated mask.
  """
  if first is None:
    return alg.Episodes.from_state(state), None
  full = (state.done & ~first).astype(jnp.float32)
  eps = alg.Episodes(reward=(full * state.info["final_return"]).sum(-1),
                     cost=(full * state.info["final_cost"]).sum(-1), count=full.sum(-1))
  return eps, first & ~state.done


def stagger(env_state: State, groups: int, episode_length: int) -> tuple[State, Any]:
  """Staggered starts of `[S, N]` envs: group j of `groups` starts `j L / G` steps into its
  first episode, so that episodes end every `L / G` steps instead of all at once. Returns
  the env state and the `[S, N]` mask of the envs whose first episode is shortened (None
  for one group)."""
  if groups <= 1:
    return env_state, None
  n = env_state.info["steps"].shape[-1]
  offset = (jnp.arange(n, dtype=jnp.int32) * groups // n) * (episode_length // groups)
  steps = jnp.broadcast_to(offset, env_state.info["steps"].shape)
  return env_state.replace(info=dict(env_state.info, steps=steps)), steps > 0


def rollout(env: Any, policy: PolicyNet, params: Any, norm: NormState, env_state: State,
            keys: jax.Array, first: jax.Array | None, *, length: int,
            obs_clip: float) -> tuple[State, Rollout, alg.Episodes, jax.Array, Any]:
  """`length` steps of the stochastic policy on `[S, N]` envs in one `lax.scan`.

  Args:
    params, norm: per-seed policy parameters and normaliser, leaves `[S, ...]`.
    keys: `[S, 2]`.
    first: `[S, N]` mask of staggered starts' shortened first episodes (`stagger`), or None.
  Returns:
    the next env state, the `Rollout` with leaves `[S, T, N, ...]`, the finished full
    episodes summed over the rollout (`[S]` leaves), the sum of step costs `[S]` and the
    updated `first`.
  """
  step_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, length))(keys), 0, 1)

  def act_one(p, nrm, obs, key):  # one seed: obs [N, O] -> action, logp, mean [N, ...]
    mean, log_std = policy.apply(p, normalize(nrm, obs, obs_clip))
    action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return action, gaussian_logp(action, mean, log_std), mean

  def body(c: tuple[State, Any], key: jax.Array) -> tuple[tuple[State, Any],
                                                          tuple[Rollout, alg.Episodes]]:
    s, fst = c
    action, logp, mean = jax.vmap(act_one)(params, norm, s.obs, key)
    # The env sees the clipped action; the update uses the sample itself (its logp).
    n = alg.step_flat(env, s, jnp.clip(action, -1.0, 1.0))
    out = Rollout(obs=s.obs, action=action, logp=logp, mean=mean, reward=n.reward,
                  cost=n.cost, terminated=n.terminated, done=n.done,
                  final_obs=n.info["final_obs"])
    eps, fst = full_episodes(n, fst)
    return (n, fst), (out, eps)

  (env_state, first), (roll, eps) = jax.lax.scan(body, (env_state, first), step_keys)
  roll = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), roll)  # [T, S, N] -> [S, T, N]
  return (env_state, roll, jax.tree.map(lambda x: x.sum(0), eps), roll.cost.sum((1, 2)),
          first)


# ---- value function -----------------------------------------------------------------------

def minibatches(tree: Any, key: jax.Array, n: int) -> Any:
  """A random split of `[B, ...]` leaves into `[n, B // n, ...]` (B divisible by n)."""
  b = jax.tree.leaves(tree)[0].shape[0]
  perm = jax.random.permutation(key, b)
  return jax.tree.map(lambda x: x[perm].reshape((n, b // n) + x.shape[1:]), tree)


def fit_value(net: ValueNet, opt: optax.GradientTransformation, params: Any, opt_state: Any,
              obs: jax.Array, target: jax.Array, key: jax.Array, *, epochs: int,
              num_minibatches: int, l2: float) -> tuple[Any, Any, jax.Array]:
  """`epochs` passes of minibatch MSE steps of `V(obs [B, O]) -> target [B]`.

  The loss adds `l2 * |params|^2` (OmniSafe's `critic_norm_coef`). Returns new params,
  optimiser state and the mean MSE of the last epoch.
  """

  def loss_fn(p, o, t):
    mse = jnp.mean((net.apply(p, o) - t) ** 2)
    reg = sum(jnp.sum(w ** 2) for w in jax.tree.leaves(p))
    return mse + l2 * reg, mse

  def sgd(c, mb):
    p, s = c
    (_, mse), g = jax.value_and_grad(loss_fn, has_aux=True)(p, *mb)
    upd, s = opt.update(g, s, p)
    return (optax.apply_updates(p, upd), s), mse

  def epoch(c, k):
    c, mse = jax.lax.scan(sgd, c, minibatches((obs, target), k, num_minibatches))
    return c, mse.mean()

  (params, opt_state), mse = jax.lax.scan(epoch, (params, opt_state),
                                          jax.random.split(key, epochs))
  return params, opt_state, mse[-1]
