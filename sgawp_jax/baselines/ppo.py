"""PPO and PPO-Lag (Schulman et al. 2017; Ray et al. 2019) on the one training loop.

The clipped surrogate over minibatch epochs, stopped early once the KL between the
rollout's policy and the updated one (over the whole batch, after an epoch) passes the
target (OmniSafe's `kl_early_stop`). The rest (rollout, GAE, value nets, normaliser,
multiplier) is `baselines.onpolicy_base.OnPolicy`.

Settings that differ from OmniSafe's on-policy Safety-Gym defaults, and why:
- 128 envs x 125 steps = 16,000 steps per update (OmniSafe: 1 env, 20,000 steps): MJX on
  CPU is fast only on wide batches; 16,000 divides the loop's log cadence.
- 10 epochs of 8 minibatches of 2,000 (OmniSafe: up to 40 epochs of 64-sample
  minibatches, ~12,500 Adam steps per update): on 2 cores that many small steps would
  cost several times the env time; the KL early stop usually ends OmniSafe's epochs early.
- Value nets: 10 epochs of 16 minibatches, fitted after the policy step (OmniSafe fits
  them inside the same minibatch loop, so its KL stop also stops the critic).
- No linear learning-rate decay (an algorithm here does not know the run's length).
- Normalised observations clipped at 10.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax

from sgawp_jax.baselines import onpolicy as op
from sgawp_jax.baselines.onpolicy_base import OnPolicy, OnPolicyConfig, PolicyBatch


@dataclass(frozen=True)
class PPOConfig(OnPolicyConfig):
  """PPO / PPO-Lag (`lagrangian=True`)."""

  lr: float = 3e-4
  """Adam learning rate of the policy."""
  clip: float = 0.2
  """epsilon of the clipped ratio."""
  epochs: int = 10
  """Most passes over the rollout per update (fewer when the KL target is passed)."""
  num_minibatches: int = 8
  """Minibatches per pass (2,000 samples at the defaults)."""
  target_kl: float = 0.02
  """Stop the epochs once the mean KL(old || new) over the batch exceeds this (0: never)."""
  entropy_coef: float = 0.0
  """Weight of the entropy bonus (OmniSafe: 0)."""

  def validate(self) -> None:
    super().validate()
    for k in ("lr", "clip", "epochs", "num_minibatches"):
      if not getattr(self, k) > 0:
        raise ValueError(f"{k} must be positive, got {getattr(self, k)}")
    if self.target_kl < 0 or self.entropy_coef < 0:
      raise ValueError(f"target_kl and entropy_coef must be >= 0, got {self.target_kl} and "
                       f"{self.entropy_coef}")
    if self.batch_size % self.num_minibatches:
      raise ValueError(f"num_envs * unroll_length = {self.batch_size} is not divisible by "
                       f"num_minibatches = {self.num_minibatches}")


def clipped_surrogate(logp: jax.Array, logp_old: jax.Array, adv: jax.Array,
                      clip: float) -> tuple[jax.Array, jax.Array]:
  """PPO's loss `-mean(min(r A, clip(r, 1-eps, 1+eps) A))`, `r = exp(logp - logp_old)`.

  All inputs `[B]`. Returns `(loss [], clip_frac [])`, the share of samples whose ratio
  lies outside `[1-eps, 1+eps]`.
  """
  ratio = jnp.exp(logp - logp_old)
  surr = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip, 1.0 + clip) * adv)
  return -surr.mean(), (jnp.abs(ratio - 1.0) > clip).astype(jnp.float32).mean()


class PPO(OnPolicy):
  """PPO (`config.lagrangian=False`) or PPO-Lag; see `OnPolicy` for the contract."""

  base_name = "PPO"
  config: PPOConfig

  def make_policy_opt(self) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(self.config.max_grad_norm),
                       optax.adam(self.config.lr))

  def policy_loss(self, p: Any, mb: PolicyBatch, batch: PolicyBatch
                  ) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """The minibatch loss and `(clip_frac, entropy)`: the clipped surrogate (FOCOPS
    replaces it). `batch` is the whole update's, for what a minibatch does not carry."""
    del batch
    cfg = self.config
    mean, log_std = self.policy_net.apply(p, mb.obs)
    loss, clip_frac = clipped_surrogate(op.gaussian_logp(mb.action, mean, log_std), mb.logp,
                                        mb.adv, cfg.clip)
    ent = op.gaussian_entropy(log_std)
    return loss - cfg.entropy_coef * ent, (clip_frac, ent)

  def policy_update(self, params: Any, opt_state: Any, batch: PolicyBatch,
                    key: jax.Array) -> tuple[Any, Any, dict[str, jax.Array]]:
    """Up to `epochs` passes of Adam steps on `policy_loss` (one seed, batch `[B, ...]`)."""
    return self.epochs(params, opt_state, batch, key, self.policy_loss, self.config.target_kl)

  def epochs(self, params: Any, opt_state: Any, batch: PolicyBatch, key: jax.Array,
             loss_fn: Any, target_kl: float) -> tuple[Any, Any, dict[str, jax.Array]]:
    """Up to `epochs` passes of minibatch Adam steps on `loss_fn(p, mb, batch) -> (loss,
    (clip_frac, entropy))`.

    A `while_loop` over epochs ends after the pass whose KL(rollout || new) exceeds
    `target_kl`; under the seed vmap every seed keeps its own stopping point (finished
    seeds are frozen).
    """
    cfg = self.config

    def sgd(c, mb):
      p, s = c
      (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(p, mb, batch)
      upd, s = self.policy_opt.update(g, s, p)
      return (optax.apply_updates(p, upd), s), (loss,) + aux

    def kl_of(p) -> jax.Array:
      mean, log_std = self.policy_net.apply(p, batch.obs)
      return op.gaussian_kl(batch.mean, batch.log_std, mean, log_std).mean()

    def epoch(c):
      i, p, s, k, _, _ = c
      k, kk = jax.random.split(k)
      (p, s), (loss, cf, ent) = jax.lax.scan(sgd, (p, s), op.minibatches(batch, kk,
                                                                          cfg.num_minibatches))
      return i + 1, p, s, k, kl_of(p), jnp.stack([loss.mean(), cf.mean(), ent.mean()])

    def go_on(c):
      i, kl = c[0], c[4]
      return (i < cfg.epochs) & ((target_kl <= 0) | (kl <= target_kl))

    zero = jnp.zeros((), jnp.float32)
    init = (jnp.zeros((), jnp.int32), params, opt_state, key, zero, jnp.zeros((3,)))
    n, params, opt_state, _, kl, m = jax.lax.while_loop(go_on, epoch, init)
    return params, opt_state, {"policy_loss": m[0], "clip_frac": m[1], "entropy": m[2],
                               "kl": kl, "epochs_done": n.astype(jnp.float32)}
