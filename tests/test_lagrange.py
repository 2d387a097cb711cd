"""The shared Lagrange multiplier (`sgawp_jax.learners.lagrange`): direction of its steps, the
projection onto lambda >= 0, the NaN no-op, the exact first Adam step, clipping, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.learners import lagrange
from sgawp_jax.learners.lagrange import LagrangeConfig

update = jax.jit(lagrange.update, static_argnums=2)


def _run(config: LagrangeConfig, costs) -> np.ndarray:
  """lambda after each of the updates with the episode costs `costs`."""
  st, out = lagrange.init(config), []
  for c in costs:
    st = update(st, jnp.asarray(c, jnp.float32), config)
    out.append(float(st.value))
  return np.asarray(out)


def test_exact_first_adam_step():
  # Adam's bias-corrected first step is exactly -lr * g / (|g| + eps) = lr * sign(J_c - d)
  # with g = -(J_c - d), whatever |g| is. optax computes the bias corrections in float32
  # (1 - 0.999 is inexact there), which moves the result by ~7e-6 relative: rtol 1e-5.
  cfg = LagrangeConfig(cost_limit=25.0, init=0.001, lr=0.035)
  st = update(lagrange.init(cfg), jnp.asarray(30.0), cfg)
  g = -(30.0 - 25.0)
  np.testing.assert_allclose(float(st.value), 0.001 - 0.035 * g / (abs(g) + 1e-8), rtol=1e-5)
  st = update(lagrange.init(cfg), jnp.asarray(1000.0), cfg)  # the size of the violation
  np.testing.assert_allclose(float(st.value), 0.036, rtol=1e-5)  # does not matter
  # Below the limit the first step goes down by lr.
  cfg = LagrangeConfig(init=0.5, lr=0.1)
  np.testing.assert_allclose(float(update(lagrange.init(cfg), jnp.asarray(5.0), cfg).value),
                             0.4, rtol=1e-5)


def test_rises_while_cost_is_above_the_limit():
  vals = _run(LagrangeConfig(cost_limit=25.0, init=0.0, lr=0.05), [40.0] * 20)
  assert np.all(np.diff(vals) > 0)
  assert vals[-1] > 0.9  # Adam: ~lr per step under a constant-sign gradient


def test_decays_to_zero_and_stays_nonnegative_below_the_limit():
  cfg = LagrangeConfig(cost_limit=25.0, init=1.0, lr=0.1)
  vals = _run(cfg, [40.0] * 3 + [0.0] * 60)
  assert np.all(np.diff(vals[3:]) <= 0)  # only down once the cost is below d
  assert np.all(vals >= 0.0)
  assert vals[-1] == 0.0  # projected, not negative, and held there


def test_nan_cost_leaves_state_unchanged():
  cfg = LagrangeConfig(init=0.3, lr=0.1)
  st = update(lagrange.init(cfg), jnp.asarray(40.0), cfg)  # a non-trivial Adam state
  same = update(st, jnp.asarray(jnp.nan), cfg)
  for a, b in zip(jax.tree.leaves(st), jax.tree.leaves(same)):
    np.testing.assert_array_equal(a, b)
  assert not np.array_equal(float(update(st, jnp.asarray(40.0), cfg).value), float(st.value))


def test_clipped_at_max_value():
  vals = _run(LagrangeConfig(init=0.0, lr=0.5, max_value=2.0), [100.0] * 10)
  assert vals.max() == 2.0 and vals[-1] == 2.0


@pytest.mark.parametrize("kp", [0.0, 0.01], ids=["plain", "pi"])
def test_vmapped_over_seeds_matches_one_by_one(kp):
  cfg = LagrangeConfig(init=0.2, lr=0.05, kp=kp)
  states = jax.tree.map(lambda x: jnp.stack([x, x]), lagrange.init(cfg))
  costs = jnp.array([40.0, 10.0])
  both = jax.vmap(lambda s, c: lagrange.update(s, c, cfg))(states, costs)
  for i in range(2):
    one = update(lagrange.init(cfg), costs[i], cfg)
    for a, b in zip(jax.tree.leaves(both), jax.tree.leaves(one)):
      np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-6)
  assert float(both.value[0]) > 0.2 > float(both.value[1])


@pytest.mark.parametrize("kw", [{"cost_limit": -1.0}, {"init": -0.1}, {"lr": 0.0},
                                {"max_value": 0.0}])
def test_bad_config_raises(kw):
  with pytest.raises(ValueError):
    lagrange.init(LagrangeConfig(**kw))


# ---- the proportional term (kp > 0) -----------------------------------------------------

def test_kp_zero_has_no_integral_leaf():
  # The plain multiplier's state, and with it every checkpoint written before kp, is unchanged.
  plain = lagrange.init(LagrangeConfig())
  assert plain.integral is None
  pi = lagrange.init(LagrangeConfig(kp=0.01))
  assert len(jax.tree.leaves(pi)) == len(jax.tree.leaves(plain)) + 1


@pytest.mark.parametrize("fn", [update, lagrange.update], ids=["jit", "nojit"])
def test_pi_integral_is_the_plain_multiplier_and_value_adds_kp_error(fn):
  costs = [45.0, 60.0, 30.0, 5.0, 0.0, 25.0, 80.0, 10.0]
  plain_cfg = LagrangeConfig(cost_limit=25.0, init=0.1, lr=0.05)
  pi_cfg = LagrangeConfig(cost_limit=25.0, init=0.1, lr=0.05, kp=0.01)
  plain, pi = lagrange.init(plain_cfg), lagrange.init(pi_cfg)
  for c in costs:
    c = jnp.asarray(c, jnp.float32)
    plain, pi = fn(plain, c, plain_cfg), fn(pi, c, pi_cfg)
    np.testing.assert_allclose(float(pi.integral), float(plain.value), rtol=1e-6)
    want = min(max(float(plain.value) + 0.01 * (float(c) - 25.0), 0.0), 100.0)
    np.testing.assert_allclose(float(pi.value), want, rtol=1e-6, atol=1e-7)


def test_pi_exact_first_step():
  # Adam's first step moves the integral by lr * sign(J_c - d); the P term adds kp (J_c - d).
  cfg = LagrangeConfig(cost_limit=25.0, init=0.1, lr=0.05, kp=0.01)
  st = update(lagrange.init(cfg), jnp.asarray(45.0), cfg)
  np.testing.assert_allclose(float(st.integral), 0.15, rtol=1e-5)
  np.testing.assert_allclose(float(st.value), 0.15 + 0.2, rtol=1e-5)


def test_pi_answers_in_proportion_to_the_violation():
  cfg = LagrangeConfig(cost_limit=25.0, init=0.0, lr=0.01, kp=0.01)
  small = update(lagrange.init(cfg), jnp.asarray(30.0), cfg)
  large = update(lagrange.init(cfg), jnp.asarray(125.0), cfg)
  assert float(small.integral) == pytest.approx(float(large.integral))  # Adam: the same step
  assert float(large.value) - float(small.value) == pytest.approx(0.01 * 95.0, rel=1e-5)


def test_pi_value_projected_while_integral_holds():
  cfg = LagrangeConfig(cost_limit=25.0, init=0.5, lr=0.01, kp=1.0, max_value=3.0)
  st = update(lagrange.init(cfg), jnp.asarray(0.0), cfg)  # 0.49 - 25 < 0
  assert float(st.value) == 0.0 and float(st.integral) == pytest.approx(0.49, rel=1e-5)
  st = update(st, jnp.asarray(100.0), cfg)  # 0.5 + 75 > max_value
  assert float(st.value) == 3.0 and float(st.integral) < 3.0


def test_pi_nan_cost_leaves_state_unchanged():
  cfg = LagrangeConfig(init=0.3, lr=0.1, kp=0.02)
  st = update(lagrange.init(cfg), jnp.asarray(40.0), cfg)
  same = update(st, jnp.asarray(jnp.nan), cfg)
  for a, b in zip(jax.tree.leaves(st), jax.tree.leaves(same)):
    np.testing.assert_array_equal(a, b)


def test_bad_kp_raises():
  with pytest.raises(ValueError, match="kp"):
    lagrange.init(LagrangeConfig(kp=-0.1))
