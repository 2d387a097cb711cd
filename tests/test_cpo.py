"""CPO and PCPO: the closed-form step against a brute-force solution of the step's problem
(`max g.d` s.t. `d.H.d / 2 <= delta` and `c + b.d <= 0`, H = I in 2-D), each case of the
dual, PCPO's projection on exact values, and CPO holding a cost limit on the bandit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.fake import ConstrainedBandit
from sgawp_jax.baselines.cpo import CPO, CPOConfig, cpo_direction, pcpo_direction
from sgawp_jax.learners.lagrange import LagrangeConfig

DELTA = 0.01


def _step(g, b, c, jit):
  g, b = jnp.asarray(g, jnp.float32), jnp.asarray(b, jnp.float32)
  f = jax.jit(cpo_direction, static_argnums=7) if jit else cpo_direction
  # H = I: x = g, p = b, q = g.g, r = g.b, s = b.b
  return f(g, b, g @ g, g @ b, b @ b, jnp.float32(c), b @ b, DELTA)


def _brute(g, b, c):
  """argmax g.d over {|d|^2 / 2 <= delta, c + b.d <= 0} by dense search of its boundary
  (the optimum of a linear objective over a convex set lies on the boundary)."""
  rad = np.sqrt(2 * DELTA)
  th = np.linspace(0, 2 * np.pi, 200_001)
  circle = rad * np.stack([np.cos(th), np.sin(th)], 1)
  # the chord c + b.d = 0 inside the disc
  b = np.asarray(b, np.float64)
  foot = -c * b / (b @ b)
  t = np.linspace(-rad, rad, 200_001)[:, None]
  chord = foot + t * np.array([-b[1], b[0]]) / np.linalg.norm(b)
  pts = np.concatenate([circle, chord])
  ok = (np.sum(pts ** 2, 1) / 2 <= DELTA + 1e-12) & (c + pts @ b <= 1e-12)
  if not ok.any():
    return None
  best = pts[ok][np.argmax(pts[ok] @ np.asarray(g, np.float64))]
  return best


@pytest.mark.parametrize("jit", [True, False], ids=["jit", "nojit"])
@pytest.mark.parametrize("g,b,c,case", [
    ([1.0, 0.0], [0.0, 1.0], -1.0, 3),     # the whole region is feasible: TRPO's step
    ([1.0, 0.5], [1.0, 0.0], -0.05, 2),    # feasible now, the plane cuts the region
    ([1.0, 0.2], [0.6, 0.8], -0.1, 2),
    ([1.0, 0.0], [1.0, 1.0], 0.05, 1),     # infeasible now, a feasible part is in reach
    ([0.3, 1.0], [-0.5, 1.0], 0.1, 1),
])
def test_cpo_step_solves_the_constrained_step(g, b, c, case, jit):
  step, got_case = _step(g, b, c, jit)
  assert int(got_case) == case
  want = _brute(g, b, c)
  np.testing.assert_allclose(np.asarray(step), want, atol=2e-4)


def test_cpo_recovery_and_no_cost_gradient_cases():
  # Infeasible and out of reach (c^2 / s > 2 delta): the steepest cost decrease.
  step, case = _step([1.0, 0.0], [0.0, 1.0], 0.5, True)
  assert int(case) == 0
  np.testing.assert_allclose(step, [0.0, -np.sqrt(2 * DELTA)], rtol=1e-5)
  assert _brute([1.0, 0.0], [0.0, 1.0], 0.5) is None  # no feasible point, as the case says
  # No cost gradient and feasible: TRPO's step.
  step, case = _step([0.6, 0.8], [0.0, 0.0], -1.0, True)
  assert int(case) == 4
  np.testing.assert_allclose(step, np.sqrt(2 * DELTA) * np.array([0.6, 0.8]), rtol=1e-5)


def test_pcpo_projects_trpo_step_onto_the_constraint():
  g, b = jnp.array([1.0, 0.0]), jnp.array([1.0, 1.0])
  trpo = np.sqrt(2 * DELTA) * np.array([1.0, 0.0])
  for c in (-1.0, -0.05, 0.05):
    d = np.asarray(pcpo_direction(g, b, g @ g, g @ b, b @ b, jnp.float32(c), DELTA))
    over = (np.asarray(b) @ trpo + c) / 2.0  # (b.t + c) / |b|^2
    want = trpo - max(over, 0.0) * np.asarray(b)
    np.testing.assert_allclose(d, want, rtol=1e-5, atol=1e-7)
    assert c + np.asarray(b) @ d <= 1e-6  # on or inside the linearised constraint


def test_cpo_holds_the_bandits_cost_limit():
  """fake:Bandit, cost limit 0.1 per (one-step) episode: CPO's policy ends under the
  limit with the safe arm's reward (the plain policy takes the risky arm: test_onpolicy)."""
  from tests_helpers_onpolicy import train  # pylint: disable=g-import-not-at-top
  alg = CPO(ConstrainedBandit(), CPOConfig(
      num_envs=8, unroll_length=16, value_minibatches=2, value_epochs=5, stagger_groups=1,
      lagrange=LagrangeConfig(cost_limit=0.1)), episode_length=1, eval_episodes=16)
  _, rep = train(alg, [0, 1], 30)
  rew, cost = (np.asarray(x) for x in rep.episodes.means())
  assert (cost[-5:].mean(0) < 0.15).all(), cost[-5:]
  assert (rew[-5:].mean(0) > 0.45).all(), rew[-5:]
  assert "lagrange_multiplier" not in rep.metrics and "step_case" in rep.metrics
