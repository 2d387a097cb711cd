"""The shielded safety policy of SGAWP: the task policy proposes, the cost
critic vetoes.

The paper's safety policy is its own actor, trained on the shared buffer with a cost
penalty. Every version of that measured here (fixed weight 1, a Lagrange multiplier, one
or two cost critics) ends at about zero reward on PointGoal1: once the penalty dominates
the actor's gradient, standing still is its optimum, while the task policy beside it
reaches ~22 reward at ~50 cost. The shield keeps the task policy's competence and spends
the cost critic only where it matters, in the spirit of Recovery RL (Thananjeyan et al.,
2021) and of the sampling filter of Conservative Safety Critics (Bharadhwaj et al., 2021):

  1. draw K candidate actions from the task policy (`proposals`), and add the safety
     actor's own action (the recovery action);
  2. score each with the safety learner's cost critic `Q_c(s, a)` and the task critic
     `Q_r(s, a)`;
  3. take the candidate of largest `Q_r` among those with `Q_c <= epsilon` (`relative`:
     `Q_c - min_j Q_c <= epsilon`, the excess over the safest candidate), or, if none is
     admissible, the candidate of least `Q_c`.

`epsilon` is learned against the cost limit `d` from the safety policy's own finished
episodes (`J_c`): `log epsilon -= lr (J_c - d) / d` per learning iteration, so the shield
tightens while the policy is over its budget and relaxes while under it. In evaluation
the candidates are deterministic (`z = 0` first, then fixed normal draws), so the
evaluated policy is a function of the state.

The safety learner's cost critic bootstraps with the safety actor's next action: `Q_c(s,
a)` is the cost of taking `a` and then following the cost-aware actor, which is what the
shield needs to know ("can it still be kept safe after `a`?").

Measured (PointGoal1, 3 seeds x 256k): the shield holds the
safety policy's cost under the limit but earns no reward. `epsilon` falls until almost
no task action is admitted, because the TD-trained `Q_c` barely ranks the actions at a
state (a range of ~0.2 over the candidates against a per-state baseline of 3.5-10). So
it is off in every preset.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from sgawp_jax.sgawp.config import ShieldConfig


@struct.dataclass
class ShieldState:
  """`log_threshold`: `[]` log epsilon (one seed)."""

  log_threshold: jax.Array

  @property
  def threshold(self) -> jax.Array:
    return jnp.exp(self.log_threshold)


def init(config: ShieldConfig) -> ShieldState:
  config.validate()
  return ShieldState(log_threshold=jnp.log(jnp.asarray(config.init_threshold, jnp.float32)))


def update(state: ShieldState, episode_cost: jax.Array, config: ShieldConfig,
           cost_limit: float) -> ShieldState:
  """One step of log epsilon against the mean episode cost `J_c` (`[]`).

  Above the limit epsilon falls (fewer admissible actions), below it rises; clipped to
  `[min_threshold, max_threshold]`. A NaN `J_c` (no episode yet), or `adaptive=False`,
  leaves it unchanged.
  """
  if not config.adaptive:
    return state
  rel = (episode_cost - cost_limit) / max(cost_limit, 1.0)
  new = jnp.clip(state.log_threshold - config.lr * rel, jnp.log(config.min_threshold),
                 jnp.log(config.max_threshold))
  return ShieldState(log_threshold=jnp.where(jnp.isfinite(episode_cost), new,
                                             state.log_threshold))


def candidate_noise(key: jax.Array | None, k: int, shape: tuple[int, ...]) -> jax.Array:
  """`[k, *shape]` standard normals; without a key fixed draws with the first row 0."""
  if key is not None:
    return jax.random.normal(key, (k,) + shape)
  z = jax.random.normal(jax.random.PRNGKey(0), (k,) + shape)
  return z.at[0].set(0.0)


def select(task_module: Any, task_state: Any, safety_module: Any, safety_state: Any,
           shield: ShieldState, obs: jax.Array, key: jax.Array | None,
           config: ShieldConfig) -> tuple[jax.Array, dict[str, jax.Array]]:
  """The shielded action of one seed.

  Args:
    task_module, safety_module: learner modules (`sgawp_jax.learners.sac` / `ddpg`);
      the safety learner must carry a cost critic.
    obs: `[B, O]`.
    key: RNG key while training (stochastic candidates and recovery action); None in
      evaluation (deterministic).
  Returns:
    action `[B, A]` and `[B]` float diagnostics: `blocked` (the task policy's first
    candidate was inadmissible), `recovery` (the safety actor's action was taken),
    `none_admissible` (no candidate had `Q_c <= epsilon`).
  """
  b, a = obs.shape[0], safety_state.spec.action_size
  k_z, k_r = (None, None) if key is None else jax.random.split(key)
  z = candidate_noise(k_z, config.candidates, (b, a))
  recovery = safety_module.act(safety_state, obs, k_r, key is None)
  cands = jnp.concatenate([task_module.proposals(task_state, obs, z), recovery[None]])
  qc = jax.vmap(lambda act: safety_module.cost_value(safety_state, obs, act))(cands)  # [K+1, B]
  qr = jax.vmap(lambda act: task_module.q_value(task_state, obs, act))(cands)  # [K+1, B]
  excess = qc - qc.min(0, keepdims=True) if config.relative else qc
  ok = excess <= shield.threshold
  any_ok = ok.any(0)
  idx = jnp.where(any_ok, jnp.argmax(jnp.where(ok, qr, -jnp.inf), 0), jnp.argmin(qc, 0))
  action = jnp.take_along_axis(cands, idx[None, :, None], 0)[0]
  diag = {"blocked": (~ok[0]).astype(jnp.float32),
          "recovery": (idx == config.candidates).astype(jnp.float32),
          "none_admissible": (~any_ok).astype(jnp.float32)}
  return action, diag
