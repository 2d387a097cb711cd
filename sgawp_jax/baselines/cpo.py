"""CPO (Achiam et al. 2017) and PCPO (Yang et al. 2020) on the TRPO machinery: the cost
enters the policy step as a constraint, not through a multiplier.

With `g` the reward surrogate's gradient, `b` the cost surrogate's (`mean(ratio A_c)`),
`H` the damped Fisher matrix (TRPO's), `x = H^-1 g`, `p = H^-1 b` (conjugate gradient),
`q = g^T x`, `r = g^T p`, `s = b^T p`, `c = J_c - d` and `delta` the KL bound:

- CPO solves the step's dual in closed form (OmniSafe 0.5.0's `cpo.py` cases 0-4):
  case 4 (no cost gradient, feasible) and 3 (the whole trust region feasible) take
  TRPO's step `sqrt(2 delta / q) x`; cases 1-2 (the constraint's plane cuts the region)
  take `(x - nu p) / lambda` with the dual's optimum `(lambda, nu)`; case 0 (infeasible:
  no point of the region meets the constraint) takes the recovery step
  `-sqrt(2 delta / s) p`, the steepest decrease of the cost. A line search of `0.8^j`
  keeps the first candidate within the KL bound whose cost surrogate rises by at most
  `max(-c, 0)` and, in cases 2-4, whose reward surrogate does not fall.
- PCPO takes TRPO's step and projects it onto the linearised constraint:
  `sqrt(2 delta / q) x - max((sqrt(2 delta / q) r + c) / s, 0) p` (the KL projection),
  with the line search's cost and KL checks only.

`c` is the mean cost of the rollout's finished episodes (OmniSafe: the last 50) minus
the limit, in episode-cost units as in OmniSafe.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from sgawp_jax.baselines import onpolicy as op
from sgawp_jax.baselines.onpolicy_base import PolicyBatch
from sgawp_jax.baselines.trpo import TRPO, TRPOConfig, conjugate_gradient

EPS = 1e-8


@dataclass(frozen=True)
class CPOConfig(TRPOConfig):
  """CPO / PCPO: TRPO's settings (the cost value and GAE always on); the line search's
  length is OmniSafe's (CPO 20, PCPO 200 steps of 0.8)."""

  lagrangian: bool = True
  backtrack_steps: int = 20


def cpo_direction(x: jax.Array, p: jax.Array, q: jax.Array, r: jax.Array, s: jax.Array,
                  c: jax.Array, bb: jax.Array, delta: float) -> tuple[jax.Array, jax.Array]:
  """CPO's step `[D]` and its case `[]` (int32 0-4) from `x = H^-1 g`, `p = H^-1 b` `[D]`,
  the scalars `q = g.x`, `r = g.p`, `s = b.p`, `c = J_c - d` and `bb = b.b`.

  `g` is the reward surrogate's gradient (the direction of ascent), so with the dual
  `max_{lambda, nu >= 0} -(q - 2 nu r + s nu^2) / (2 lambda) + nu c - lambda delta` the
  optimum is `nu = (lambda c + r)_+ / s` and the step `(x - nu p) / lambda`. (Written for
  the loss's gradient `-g`, as in the CPO paper's appendix, `r` changes sign; OmniSafe
  0.5.0 uses those formulas with the reward's `r`, `cpo.py:284-335`.)"""
  a_ = q - r ** 2 / (s + EPS)
  b_ = 2.0 * delta - c ** 2 / (s + EPS)
  case = jnp.where((bb <= 1e-6) & (c < 0), 4,
                   jnp.where((c < 0) & (b_ < 0), 3,
                             jnp.where(c < 0, 2, jnp.where(b_ >= 0, 1, 0))))
  # cases 3, 4: TRPO's step
  trpo = jnp.sqrt(2.0 * delta / (q + EPS)) * x
  # cases 1, 2: the dual's optimum over the two pieces of its domain (split at rho)
  lam_a = jnp.sqrt(jnp.maximum(a_, 0.0) / jnp.where(b_ > 0, b_, EPS))
  lam_b = jnp.sqrt(q / (2.0 * delta))
  # nu > 0 exactly for lambda on one side of rho = -r / c: the dual has one piece there
  # (f_a) and another where nu = 0 (f_b); each optimum is projected onto its piece, and a
  # piece outside lambda >= 0 is left out.
  rho = -r / (c + EPS)
  rho_pos = jnp.maximum(rho, 0.0)
  big = jnp.inf
  neg = c < 0
  lam_a = jnp.where(neg, jnp.clip(lam_a, 0.0, rho_pos), jnp.clip(lam_a, rho_pos, big))
  lam_b = jnp.where(neg, jnp.clip(lam_b, rho_pos, big), jnp.clip(lam_b, 0.0, rho_pos))
  ok_a = ~neg | (rho >= 0)
  ok_b = neg | (rho >= 0)
  f_a = -0.5 * (a_ / (lam_a + EPS) + b_ * lam_a) + r * c / (s + EPS)
  f_b = -0.5 * (q / (lam_b + EPS) + 2.0 * delta * lam_b)
  f_a, f_b = jnp.where(ok_a, f_a, -big), jnp.where(ok_b, f_b, -big)
  lam = jnp.where(f_a >= f_b, lam_a, lam_b)
  nu = jnp.maximum(lam * c + r, 0.0) / (s + EPS)
  dual = (x - nu * p) / (lam + EPS)
  # case 0: recover, the steepest decrease of the cost within the region
  recover = -jnp.sqrt(2.0 * delta / (s + EPS)) * p
  step = jnp.where(case >= 3, trpo, jnp.where(case >= 1, dual, recover))
  return step, case.astype(jnp.int32)


def pcpo_direction(x: jax.Array, p: jax.Array, q: jax.Array, r: jax.Array, s: jax.Array,
                   c: jax.Array, delta: float) -> jax.Array:
  """PCPO's step `[D]`: TRPO's step projected (in the KL metric) onto the linearised
  constraint `c + b^T d <= 0`."""
  alpha = jnp.sqrt(2.0 * delta / (q + EPS))
  return alpha * x - jnp.maximum((alpha * r + c) / (s + EPS), 0.0) * p


def constrained_line_search(surr_r: Callable[[jax.Array], jax.Array],
                            surr_c: Callable[[jax.Array], jax.Array],
                            kl: Callable[[jax.Array], jax.Array], theta: jax.Array,
                            step: jax.Array, c: jax.Array, check_reward: jax.Array, *,
                            max_kl: float, coef: float, steps: int
                            ) -> tuple[jax.Array, jax.Array]:
  """The first `theta + coef^j step` (j < `steps`) whose KL is finite and within `max_kl`,
  whose cost surrogate rises by at most `max(-c, 0)` and, where `check_reward`, whose
  reward surrogate does not fall; `(theta [D], frac [])`, `(theta, 0)` if none."""
  fracs = coef ** jnp.arange(steps, dtype=jnp.float32)
  cands = theta[None] + fracs[:, None] * step[None]
  r0, c0 = surr_r(theta), surr_c(theta)
  rs, cs, kls = jax.vmap(surr_r)(cands), jax.vmap(surr_c)(cands), jax.vmap(kl)(cands)
  ok = (jnp.isfinite(kls) & jnp.isfinite(rs) & jnp.isfinite(cs) & (kls <= max_kl)
        & (cs - c0 <= jnp.maximum(-c, 0.0)) & (~check_reward | (rs - r0 >= 0.0)))
  first = jnp.argmax(ok)
  accepted = ok.any()
  return jnp.where(accepted, cands[first], theta), jnp.where(accepted, fracs[first], 0.0)


class CPO(TRPO):
  """CPO; see the module docstring."""

  base_name = "CPO"
  constrains_step = True
  config: CPOConfig

  def _direction(self, x, p, q, r, s, c, bb):  # -> (step, case)
    return cpo_direction(x, p, q, r, s, c, bb, self.config.target_kl)

  def policy_update(self, params: Any, opt_state: Any, batch: PolicyBatch,
                    key: jax.Array) -> tuple[Any, Any, dict[str, jax.Array]]:
    """One constrained trust-region step (one seed, batch `[B, ...]`)."""
    del key
    cfg = self.config
    theta0, unravel = ravel_pytree(params)

    def dist(theta):
      return self.policy_net.apply(unravel(theta), batch.obs)

    def ratio(theta):
      mean, log_std = dist(theta)
      return jnp.exp(op.gaussian_logp(batch.action, mean, log_std) - batch.logp)

    surr_r = lambda th: jnp.mean(ratio(th) * batch.adv)
    surr_c = lambda th: jnp.mean(ratio(th) * batch.cost_adv)

    def kl(theta):
      mean, log_std = dist(theta)
      return op.gaussian_kl(batch.mean, batch.log_std, mean, log_std).mean()

    g, b = jax.grad(surr_r)(theta0), jax.grad(surr_c)(theta0)
    kl_grad = jax.grad(kl)

    def fvp(v):
      return jax.jvp(kl_grad, (theta0,), (v,))[1] + cfg.cg_damping * v

    x = conjugate_gradient(fvp, g, iters=cfg.cg_iters)
    p = conjugate_gradient(fvp, b, iters=cfg.cg_iters)
    q, r, s = jnp.vdot(x, fvp(x)), jnp.vdot(g, p), jnp.vdot(b, p)
    c = batch.cost_excess
    step, case = self._direction(x, p, q, r, s, c, jnp.vdot(b, b))
    theta, frac = constrained_line_search(
        surr_r, surr_c, kl, theta0, step, c, case >= 2, max_kl=cfg.target_kl,
        coef=cfg.backtrack_coef, steps=cfg.backtrack_steps)
    _, log_std = dist(theta)
    return unravel(theta), opt_state, {
        "policy_loss": -surr_r(theta), "cost_surrogate": surr_c(theta), "kl": kl(theta),
        "entropy": op.gaussian_entropy(log_std), "step_case": case.astype(jnp.float32),
        "line_search_accepted": (frac > 0).astype(jnp.float32), "step_frac": frac,
        "cost_excess": c}


@dataclass(frozen=True)
class PCPOConfig(CPOConfig):
  backtrack_steps: int = 200


class PCPO(CPO):
  """PCPO; see the module docstring. `step_case` is 0 where the projection is active."""

  base_name = "PCPO"
  config: PCPOConfig

  def _direction(self, x, p, q, r, s, c, bb):
    del bb
    d = pcpo_direction(x, p, q, r, s, c, self.config.target_kl)
    alpha = jnp.sqrt(2.0 * self.config.target_kl / (q + EPS))
    active = (alpha * r + c) / (s + EPS) > 0
    # The line search checks cost and KL only (OmniSafe calls it with case 0).
    return d, jnp.where(active, 0, 1).astype(jnp.int32)
