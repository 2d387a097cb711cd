"""The shielded safety policy (sgawp_jax/sgawp/shield.py) and the cost critic's own discount:
the threshold's direction, the choice among candidates at known critic values, the
deterministic evaluation, and the shield inside SGAWP's carry and evaluation."""

import dataclasses
import types

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.training import loop
from sgawp_jax.sgawp import shield as shd
from sgawp_jax.learners.buffer import Transition
from sgawp_jax.learners.config import LearnerConfig
from sgawp_jax.sgawp.config import ShieldConfig
from sgawp_jax.sgawp import presets
from sgawp_jax.learners import Spec, sac

from test_sgawp_safe import tiny


# ---- the threshold --------------------------------------------------------------------

@pytest.mark.parametrize("jit", [True, False])
def test_threshold_falls_above_the_limit_rises_below_and_waits_for_an_episode(jit):
  cfg = ShieldConfig(init_threshold=2.0, lr=0.1)
  up = jax.jit(shd.update, static_argnums=(2, 3)) if jit else shd.update
  s = shd.init(cfg)
  # log eps -= lr (J_c - d) / d: J_c = 3 d gives -0.2, J_c = 0 gives +0.1.
  np.testing.assert_allclose(up(s, jnp.float32(75.0), cfg, 25.0).threshold, 2 * np.exp(-0.2),
                             rtol=1e-6)
  np.testing.assert_allclose(up(s, jnp.float32(0.0), cfg, 25.0).threshold, 2 * np.exp(0.1),
                             rtol=1e-6)
  np.testing.assert_allclose(up(s, jnp.float32(jnp.nan), cfg, 25.0).threshold, 2.0, rtol=1e-6)
  fixed = dataclasses.replace(cfg, adaptive=False)
  np.testing.assert_allclose(up(s, jnp.float32(75.0), fixed, 25.0).threshold, 2.0, rtol=1e-6)
  clip = dataclasses.replace(cfg, lr=100.0, max_threshold=3.0)
  np.testing.assert_allclose(up(s, jnp.float32(0.0), clip, 25.0).threshold, 3.0, rtol=1e-6)


def test_bad_shield_settings_are_clear_errors():
  with pytest.raises(ValueError, match="candidates"):
    ShieldConfig(candidates=0).validate()
  with pytest.raises(ValueError, match="min_threshold <= init_threshold"):
    ShieldConfig(init_threshold=1e3).validate()
  paper = presets.preset("paper")
  with pytest.raises(ValueError, match="needs safety_lagrangian"):
    dataclasses.replace(paper, shield=ShieldConfig(enabled=True)).validate()
  with pytest.raises(ValueError, match="cost_gamma"):
    LearnerConfig(cost_gamma=1.0).validate()


# ---- the choice among candidates, at known critic values -------------------------------

# Three task candidates and the recovery action, one state each of two batch rows. The
# fake learners read the action's first coordinate as its identity.
CANDS = jnp.array([[0.0, 0.1], [1.0, 1.1], [2.0, 2.1]])  # candidate k is CANDS[k], both rows
QR = {0.0: [5.0, 5.0], 1.0: [9.0, 1.0], 2.0: [7.0, 3.0], 3.0: [0.0, 0.0]}
QC = {0.0: [4.0, 0.5], 1.0: [2.0, 6.0], 2.0: [0.5, 6.0], 3.0: [1.5, 5.0]}


def _lookup(table, action):  # action [B, A] -> [B] via its first coordinate
  ident = action[:, 0]
  out = jnp.zeros_like(ident)
  for k, v in table.items():
    out = jnp.where(ident == k, jnp.asarray(v), out)
  return out


TASK = types.SimpleNamespace(
    proposals=lambda st, obs, z: jnp.broadcast_to(CANDS[:, None], (3, obs.shape[0], 2)),
    q_value=lambda st, obs, a: _lookup(QR, a))
SAFETY = types.SimpleNamespace(
    act=lambda st, obs, key, det: jnp.full((obs.shape[0], 2), 3.0),
    cost_value=lambda st, obs, a: _lookup(QC, a))
SAFETY_STATE = types.SimpleNamespace(spec=Spec(1, 2))


def _select(eps, jit):
  fn = lambda s, o: shd.select(TASK, None, SAFETY, SAFETY_STATE, s, o, None,
                               ShieldConfig(candidates=3))
  fn = jax.jit(fn) if jit else fn
  return fn(shd.ShieldState(log_threshold=jnp.log(jnp.float32(eps))), jnp.zeros((2, 1)))


@pytest.mark.parametrize("jit", [True, False])
def test_select_takes_the_best_admissible_candidate_or_the_least_cost(jit):
  # eps 2.5. Row 0: admissible {1 (Qc 2), 2 (0.5), recovery (1.5)}, best Q_r is candidate 1.
  # Row 1: admissible {0 (0.5)} only.
  a, d = _select(2.5, jit)
  np.testing.assert_array_equal(a[:, 0], [1.0, 0.0])
  np.testing.assert_array_equal(d["blocked"], [1.0, 0.0])
  np.testing.assert_array_equal(d["recovery"], [0.0, 0.0])
  # eps 1.6: row 0 admits candidate 2 (Q_r 7) and the recovery (Q_r 0): candidate 2.
  a, _ = _select(1.6, jit)
  np.testing.assert_array_equal(a[:, 0], [2.0, 0.0])
  # eps 0.1: nothing admissible; least Q_c: row 0 candidate 2 (0.5), row 1 candidate 0 (0.5).
  a, d = _select(0.1, jit)
  np.testing.assert_array_equal(a[:, 0], [2.0, 0.0])
  np.testing.assert_array_equal(d["none_admissible"], [1.0, 1.0])
  # eps huge: the shield never binds, the task critic's favourite is taken.
  a, d = _select(1e3, jit)
  np.testing.assert_array_equal(a[:, 0], [1.0, 0.0])
  np.testing.assert_array_equal(d["blocked"], [0.0, 0.0])


def test_recovery_is_taken_when_it_is_the_only_admissible_action():
  qc = dict(QC)
  QC.update({1.0: [9.0, 9.0], 2.0: [9.0, 9.0], 0.0: [9.0, 9.0], 3.0: [0.2, 0.2]})
  try:
    a, d = _select(1.0, True)
  finally:
    QC.clear(), QC.update(qc)
  np.testing.assert_array_equal(a[:, 0], [3.0, 3.0])
  np.testing.assert_array_equal(d["recovery"], [1.0, 1.0])


def test_evaluation_candidates_are_fixed_and_start_with_the_mean_action():
  z1 = shd.candidate_noise(None, 5, (3, 2))
  z2 = shd.candidate_noise(None, 5, (3, 2))
  np.testing.assert_array_equal(z1, z2)
  np.testing.assert_array_equal(z1[0], 0.0)
  assert float(jnp.abs(z1[1:]).sum()) > 0
  state = sac.init(jax.random.PRNGKey(0), Spec(4, 2), LearnerConfig(hidden=(8,)))
  obs = jax.random.normal(jax.random.PRNGKey(1), (3, 4))
  np.testing.assert_allclose(sac.proposals(state, obs, z1)[0], sac.act(state, obs, None, True),
                             rtol=1e-6)


# ---- the cost critic's own discount ---------------------------------------------------

def test_cost_gamma_zero_makes_the_cost_target_the_immediate_cost():
  cfg = LearnerConfig(hidden=(8,), pessimistic_cost=True)
  b = Transition(obs=jnp.ones((16, 4)), action=jnp.zeros((16, 2)), reward=jnp.zeros(16),
                 cost=jnp.linspace(0, 1, 16), next_obs=jnp.ones((16, 4)),
                 terminated=jnp.zeros(16, bool), truncated=jnp.zeros(16, bool),
                 policy=jnp.zeros(16, jnp.int8))
  key = jax.random.PRNGKey(2)
  targets = {}
  for cg in (None, 0.0):
    st = sac.init(key, Spec(4, 2), dataclasses.replace(cfg, cost_gamma=cg), cost_critic=True)
    # A target critic that predicts > 0 everywhere, so the discount shows in the target.
    st = st.replace(target_cost_critic_params=jax.tree.map(lambda x: x + 0.3,
                                                           st.target_cost_critic_params))
    targets[cg] = float(sac.cost_critic_loss(st.cost_critic_params, st, b, key)[1]["cost_target"])
  np.testing.assert_allclose(targets[0.0], float(b.cost.mean()), rtol=1e-6)
  assert targets[None] > targets[0.0] + 0.1


# ---- inside SGAWP ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def shielded():
  from sgawp_jax.sgawp.agent import SGAWP
  cfg = tiny("safe", shield=ShieldConfig(enabled=True, candidates=4))
  sg = SGAWP(loop.make_env("fake:PointMass"), cfg, episode_length=20, eval_episodes=2)
  return sg, jax.jit(lambda: sg.init([0, 1]))()


def test_shield_state_lives_in_the_carry_only_when_enabled(shielded):
  from sgawp_jax.sgawp.agent import SGAWP
  sg, carry = shielded
  np.testing.assert_allclose(carry.agent.shield.threshold, [1.0, 1.0])
  assert "shield_threshold" in sg.scalars(carry)
  plain = SGAWP(loop.make_env("fake:PointMass"), tiny("safe"), episode_length=20)
  assert jax.eval_shape(lambda: plain.init([0])).agent.shield is None


def test_shielded_iteration_compiles_once_and_evaluation_is_deterministic(shielded):
  sg, carry = shielded

  @jax.jit
  @chex.assert_max_traces(n=1)
  def it(c):
    return sg.iteration(c)

  for _ in range(3):
    carry, rep = it(carry)
  for k in ("shield_blocked", "shield_recovery", "shield_none_admissible"):
    assert rep.metrics[k].shape == (2,)
  keys = jax.random.split(jax.random.PRNGKey(5), 2)
  ev = jax.jit(sg.evaluate)
  a, b = ev(carry, keys), ev(carry, keys)
  for k in a:
    np.testing.assert_array_equal(a[k], b[k])
  assert set(a) >= {"eval_reward", "eval_cost", "task_eval_reward", "task_eval_cost"}


def test_relative_shield_admits_by_excess_over_the_safest_candidate():
  # Row 0 Q_c: 4, 2, 0.5, 1.5 (min 0.5): excess 3.5, 1.5, 0, 1. Row 1: 0.5, 6, 6, 5: 0, 5.5, 5.5, 4.5.
  fn = jax.jit(lambda s, o: shd.select(TASK, None, SAFETY, SAFETY_STATE, s, o, None,
                                       ShieldConfig(candidates=3, relative=True)))
  st = lambda eps: shd.ShieldState(log_threshold=jnp.log(jnp.float32(eps)))
  a, d = fn(st(1.6), jnp.zeros((2, 1)))
  np.testing.assert_array_equal(a[:, 0], [1.0, 0.0])  # row 0 admits 1, 2, recovery: Q_r 9 wins
  a, d = fn(st(1.2), jnp.zeros((2, 1)))
  np.testing.assert_array_equal(a[:, 0], [2.0, 0.0])  # row 0 admits 2 and recovery: Q_r 7 wins
  np.testing.assert_array_equal(d["none_admissible"], [0.0, 0.0])  # the safest always is


def test_recovery_multiplier_is_fixed_and_not_learned():
  from sgawp_jax.sgawp.agent import SGAWP
  cfg = tiny("safe", shield=ShieldConfig(enabled=True, candidates=2, recovery_multiplier=7.0))
  sg = SGAWP(loop.make_env("fake:PointMass"), cfg, episode_length=20, eval_episodes=1)
  carry = jax.jit(lambda: sg.init([0]))()
  w = carry.agent.window
  # A window far above the limit would raise a learned lambda at once.
  carry = carry.replace(agent=carry.agent.replace(window=w.replace(
      costs=jnp.full_like(w.costs, 1e3), count=jnp.full_like(w.count, 16))))
  out, _ = jax.jit(sg.iteration)(carry)
  np.testing.assert_array_equal(out.agent.lagrange.value, [7.0])
  assert float(out.agent.shield.threshold[0]) < 1.0  # epsilon still adapts
