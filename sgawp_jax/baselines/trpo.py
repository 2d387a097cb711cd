"""TRPO and TRPO-Lag (Schulman et al. 2015; Ray et al. 2019) on the one training loop.

One natural-gradient step per rollout: the surrogate's gradient g, conjugate gradient
for `x = F^-1 g` with F the Fisher matrix (the Hessian of the mean KL at the rollout's
policy, applied as a Hessian-vector product, plus damping), the largest step
`sqrt(2 delta / x^T F x) x` of the trust region, and a backtracking line search over
`beta^j` of it that takes the first candidate whose KL is within delta *and* whose
surrogate improves; if none does, the policy stays as it was. The rest (rollout, GAE,
value nets, normaliser, multiplier) is `baselines.onpolicy_base.OnPolicy`.

Settings that differ from OmniSafe's TRPO defaults, and why: the same batch and value
settings as PPO (see `baselines.ppo`); the line search evaluates all candidates at once
(a vmap over `beta^j`, cheap at 64x64) and takes the first accepted one, which is the
sequential search's answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from sgawp_jax.baselines import onpolicy as op
from sgawp_jax.baselines.onpolicy_base import OnPolicy, OnPolicyConfig, PolicyBatch


@dataclass(frozen=True)
class TRPOConfig(OnPolicyConfig):
  """TRPO / TRPO-Lag (`lagrangian=True`)."""

  target_kl: float = 0.01
  """delta: the trust region's bound on the mean KL(old || new) (OmniSafe TRPO: 0.01)."""
  cg_iters: int = 15
  """Conjugate-gradient iterations for F^-1 g."""
  cg_damping: float = 0.1
  """Added to the Fisher-vector product (F + damping I) for a well-posed solve."""
  backtrack_coef: float = 0.8
  """beta: the line search tries beta^j times the full step, j = 0, 1, ..."""
  backtrack_steps: int = 15
  """How many step sizes the line search tries."""

  def validate(self) -> None:
    super().validate()
    for k in ("target_kl", "cg_iters", "cg_damping", "backtrack_steps"):
      if not getattr(self, k) > 0:
        raise ValueError(f"{k} must be positive, got {getattr(self, k)}")
    if not 0.0 < self.backtrack_coef < 1.0:
      raise ValueError(f"backtrack_coef must be in (0, 1), got {self.backtrack_coef}")


def conjugate_gradient(avp: Callable[[jax.Array], jax.Array], b: jax.Array, *, iters: int,
                       tol: float = 1e-10) -> jax.Array:
  """Solves `A x = b` for an SPD `A` given as `avp(v) = A v`; `b [D] -> x [D]`.

  A fixed number of iterations (jit-friendly); once the squared residual falls below
  `tol` the iterate is frozen (no 0/0 from an exhausted search direction).
  """

  def body(_, c):
    x, r, p, rr = c
    ap = avp(p)
    live = rr > tol
    alpha = jnp.where(live, rr / jnp.where(live, jnp.vdot(p, ap), 1.0), 0.0)
    x, r = x + alpha * p, r - alpha * ap
    rr_new = jnp.vdot(r, r)
    p = jnp.where(live, r + rr_new / jnp.where(live, rr, 1.0) * p, p)
    return x, r, p, jnp.where(live, rr_new, rr)

  x0 = jnp.zeros_like(b)
  x, *_ = jax.lax.fori_loop(0, iters, body, (x0, b, b, jnp.vdot(b, b)))
  return x


def line_search(surrogate: Callable[[jax.Array], jax.Array],
                kl: Callable[[jax.Array], jax.Array], theta: jax.Array, step: jax.Array, *,
                max_kl: float, coef: float, steps: int) -> tuple[jax.Array, jax.Array]:
  """Backtracking over `theta + coef^j step`, j < `steps`, on flat parameters `[D]`.

  Accepts the first candidate with a finite surrogate above `surrogate(theta)` and
  `kl <= max_kl`. Returns `(new theta [D], frac [])`: frac = coef^j of the accepted
  step, 0 (and theta unchanged, bit for bit) when none is accepted.
  """
  fracs = coef ** jnp.arange(steps, dtype=jnp.float32)
  cands = theta[None] + fracs[:, None] * step[None]
  surr, kls = jax.vmap(surrogate)(cands), jax.vmap(kl)(cands)
  ok = jnp.isfinite(surr) & jnp.isfinite(kls) & (surr > surrogate(theta)) & (kls <= max_kl)
  first = jnp.argmax(ok)
  accepted = ok.any()
  return jnp.where(accepted, cands[first], theta), jnp.where(accepted, fracs[first], 0.0)


class TRPO(OnPolicy):
  """TRPO (`config.lagrangian=False`) or TRPO-Lag; see `OnPolicy` for the contract."""

  base_name = "TRPO"
  config: TRPOConfig

  def policy_update(self, params: Any, opt_state: Any, batch: PolicyBatch,
                    key: jax.Array) -> tuple[Any, Any, dict[str, jax.Array]]:
    """One trust-region step (one seed, batch `[B, ...]`); `opt_state` passes through."""
    del key
    cfg = self.config
    theta0, unravel = ravel_pytree(params)

    def dist(theta):
      return self.policy_net.apply(unravel(theta), batch.obs)

    def surrogate(theta):  # mean importance-weighted advantage (to maximise)
      mean, log_std = dist(theta)
      ratio = jnp.exp(op.gaussian_logp(batch.action, mean, log_std) - batch.logp)
      return jnp.mean(ratio * batch.adv)

    def kl(theta):
      mean, log_std = dist(theta)
      return op.gaussian_kl(batch.mean, batch.log_std, mean, log_std).mean()

    g = jax.grad(surrogate)(theta0)
    kl_grad = jax.grad(kl)

    def fvp(v):  # (F + damping I) v, forward-over-reverse Hessian-vector product
      return jax.jvp(kl_grad, (theta0,), (v,))[1] + cfg.cg_damping * v

    x = conjugate_gradient(fvp, g, iters=cfg.cg_iters)
    xfx = jnp.vdot(x, fvp(x))
    step = jnp.sqrt(2.0 * cfg.target_kl / jnp.maximum(xfx, 1e-12)) * x
    theta, frac = line_search(surrogate, kl, theta0, step, max_kl=cfg.target_kl,
                              coef=cfg.backtrack_coef, steps=cfg.backtrack_steps)
    _, log_std = dist(theta)
    return unravel(theta), opt_state, {
        "policy_loss": -surrogate(theta), "kl": kl(theta), "entropy": op.gaussian_entropy(log_std),
        "line_search_accepted": (frac > 0).astype(jnp.float32), "step_frac": frac}
