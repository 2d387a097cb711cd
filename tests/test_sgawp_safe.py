"""SGAWP's switches beyond the paper: the presets, the threshold over every finished episode, the
ICM's stop-gradient, the safety learner's multiplier, and a probe where `safe` beats
`paper` on reward with both inside the cost limit."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.sgawp import curiosity as icm
from sgawp_jax.training import loop
from sgawp_jax.sgawp import threshold as thr
from sgawp_jax.cli import train as train_cli
from sgawp_jax.learners.buffer import Transition
from sgawp_jax.sgawp.config import CuriosityConfig, SGAWPConfig
from sgawp_jax.sgawp import presets
from sgawp_jax.sgawp.presets import make_config, with_action_repeat
from sgawp_jax.learners import Spec
from sgawp_jax.learners.networks import ICM


def formula(x):
  x = np.asarray(x, np.float64)
  return (x.min() + 4 * x.mean() + x.max()) / 6


# ---- presets ------------------------------------------------------------------------

def test_paper_preset_is_the_papers_algorithm_and_the_combos_build_on_it():
  p = presets.preset("paper")
  assert p.safety.conservative and p.safety.cost_coef == 1.0 and not p.safety_lagrangian
  assert not p.threshold.all_episodes and not p.curiosity.stop_target_grad
  assert p == make_config("sac", "ddpg")  # the README's SAC-SPDDPG
  assert make_config("ddpg", "sac").safety.conservative
  s = presets.preset("safe")
  assert s.safety_lagrangian and not s.safety.conservative and s.safety.algo == "sac"
  assert s.threshold.all_episodes and s.curiosity.stop_target_grad and s.safety.pessimistic_cost
  g = presets.preset("guided")
  assert g == dataclasses.replace(s, safety_deterministic=True, safety_guided=True,
                                  safety=dataclasses.replace(s.safety, guide_weight=0.3))
  a = presets.preset("guided-ar10")
  assert a == with_action_repeat(g, 10, curiosity_scale=g.curiosity.scale)
  assert a.action_repeat == 10 and a.curiosity.scale == g.curiosity.scale  # as measured
  assert a.task.gamma == a.safety.gamma == pytest.approx(0.99 ** 10)
  assert a.lagrange.lr == pytest.approx(2e-3) and a.lagrange.cost_limit == 20.0
  assert dataclasses.replace(a, action_repeat=1, task=g.task, safety=g.safety,
                             lagrange=g.lagrange) == g  # nothing else changed
  u = presets.preset("guided-ar10-utd16-gate")
  assert u.updates_per_iter == 16 and u.safety.guide_gate and not u.task.guide_gate
  assert dataclasses.replace(u, updates_per_iter=4, safety=a.safety) == a
  w = presets.preset("guided-lagrangian")
  assert w.lagrange.lr == 5e-4 and w.lagrange.init == 0.5
  assert dataclasses.replace(w, lagrange=u.lagrange) == u
  slow = presets.preset("guided-ar10-utd16-gate-slowlam")  # lambda from 0, as it was run
  assert slow.lagrange.init == 0.0 and slow == dataclasses.replace(
      w, lagrange=dataclasses.replace(w.lagrange, init=0.0))
  assert w.curiosity.scale == 0.01  # per transition of 10 env steps, as it was measured
  assert list(presets.PRESETS) == ["paper", "guided-lagrangian"]  # the others unlisted
  with pytest.raises(ValueError, match="unknown preset"):
    presets.preset("fast")


def test_cli_preset_then_field_override():
  cmd = train_cli.parse_train(["--preset", "paper", "--threshold.k-episodes", "4"])
  assert cmd.config == dataclasses.replace(
      presets.preset("paper"), threshold=dataclasses.replace(presets.preset("paper").threshold,
                                                           k_episodes=4))
  assert train_cli.parse_train(["--preset", "safe"]).config == presets.preset("safe")
  for name in ("guided-ar10", "guided-ar10-utd16-gate", "guided-lagrangian"):
    assert train_cli.parse_train(["--preset", name]).config == presets.preset(name)
  with pytest.raises(ValueError, match="unknown preset"):
    train_cli.parse_train(["--preset", "nope"])
  with pytest.raises(ValueError, match="not both"):
    train_cli.parse_train(["--preset", "safe", "--combo", "SAC-SPSAC"])


def test_main_job_command_line_is_the_improved_preset_on_a_budget_that_fits():
  """scripts/run.sh's fixed arguments parse to the preset, with a budget and cadence that
  are multiples of its 320-step iteration (else the job would stop at start-up)."""
  import pathlib
  import shlex
  script = (pathlib.Path(__file__).parents[1] / "scripts" / "run.sh").read_text()
  preset = shlex.split(script.split("preset=(", 1)[1].split(")", 1)[0])
  line = next(l for l in script.splitlines() if l.startswith("exec .venv/bin/sgawp train"))
  fixed = shlex.split(line)[4:]
  assert fixed[-1] == '$@' and "--preset" not in fixed
  cmd = train_cli.parse_train(preset + fixed[:-1])
  assert cmd.config == presets.preset("guided-lagrangian")
  assert (cmd.run.env, cmd.run.total_steps) == ("PointGoal1", 1_000_000)
  cmd.run.validate(cmd.config.steps_per_iter)


# ---- threshold over every finished episode ------------------------------------------

def test_threshold_counts_every_episode_that_ends_in_one_step():
  k, n = 2, 4
  minima = jnp.array([-0.5, 0.1, -2.0, 0.3])
  done = jnp.ones((n,), bool)
  old = jax.jit(thr.observe)(thr.init(n, k), minima, done)
  new = jax.jit(thr.observe)(thr.init(n, k, all_episodes=True), minima, done)
  np.testing.assert_allclose(old.value, formula([-0.5, 0.1]), rtol=1e-6)  # 2 of 4 counted
  np.testing.assert_allclose(new.value, formula([-0.5, 0.1, -2.0, 0.3]), rtol=1e-6)
  assert int(new.count) == 0 and int(new.updates) == 1
  assert new.pending.shape == (k + n - 1,)


def test_threshold_all_episodes_carries_a_partial_list_over():
  k, n = 3, 4
  st = thr.init(n, k, all_episodes=True)
  obs = jax.jit(thr.observe)
  st = obs(st, jnp.array([1.0, 2.0, -1.0, 5.0]), jnp.array([True, False, False, True]))
  assert int(st.count) == 2 and bool(jnp.isneginf(st.value))  # 2 < K: no estimate yet
  # Three more end (env 1 min 2.0 -> 0.5 now, env 2 min -1.0, env 3 new episode 4.0): 5 >= K.
  st = obs(st, jnp.array([9.0, 0.5, 3.0, 4.0]), jnp.array([False, True, True, True]))
  np.testing.assert_allclose(st.value, formula([1.0, 5.0, 0.5, -1.0, 4.0]), rtol=1e-6)
  assert int(st.count) == 0 and int(st.updates) == 1
  np.testing.assert_array_equal(st.episode_min, [9.0, np.inf, np.inf, np.inf])  # env 0 runs on


def test_masked_three_point_ignores_invalid_and_infinite_slots():
  x = jnp.array([1.0, -jnp.inf, 3.0, 7.0])
  valid = jnp.array([True, False, True, False])
  np.testing.assert_allclose(thr.masked_three_point(x, valid), formula([1.0, 3.0]), rtol=1e-6)


# ---- ICM stop-gradient ----------------------------------------------------------------

def _icm_grads(stop: bool):
  spec = Spec(3, 2)
  cfg = CuriosityConfig(feature_dim=4, hidden=(8,), forward_weight=1.0, stop_target_grad=stop)
  st = icm.init(jax.random.PRNGKey(0), spec, cfg)
  k1, k2, k3 = jax.random.split(jax.random.PRNGKey(1), 3)
  b = Transition(obs=jax.random.normal(k1, (5, 3)), action=jax.random.normal(k2, (5, 2)),
                 reward=jnp.zeros(5), cost=jnp.zeros(5), next_obs=jax.random.normal(k3, (5, 3)),
                 terminated=jnp.zeros(5, bool), truncated=jnp.zeros(5, bool),
                 policy=jnp.zeros(5, jnp.int8))
  g = jax.grad(lambda p: icm.loss(p, st, b)[0])(st.params)
  return st, b, g


def test_icm_stop_gradient_equals_a_forward_loss_with_frozen_targets():
  st, b, g = _icm_grads(stop=True)
  net = ICM((8,), 4, 2)
  enc = lambda p, o: net.apply(p, o, method=lambda m, x: m.encoder(x))

  def ref(p):  # phi(s') as a constant: gradient only through phi(s) and the forward model
    f, target = enc(p, b.obs), jax.lax.stop_gradient(enc(p, b.next_obs))
    pred = net.apply(p, jnp.concatenate([f, b.action], -1),
                     method=lambda m, x: m.forward_model(x))
    return (0.5 * jnp.sum((pred - target) ** 2, -1)).mean()

  want = jax.grad(ref)(st.params)
  jax.tree.map(lambda a, w: np.testing.assert_allclose(a, w, rtol=1e-5, atol=1e-7), g, want)
  _, _, g_full = _icm_grads(stop=False)  # without it the encoder also gets the s' path
  enc_diff = jax.tree.map(lambda a, w: float(jnp.abs(a - w).max()),
                          g_full["params"]["encoder"], want["params"]["encoder"])
  assert max(jax.tree.leaves(enc_diff)) > 1e-4
  # The forward model's gradient is the same either way (the stop only cuts the encoder).
  jax.tree.map(lambda a, w: np.testing.assert_allclose(a, w, rtol=1e-5, atol=1e-7),
               g_full["params"]["forward_model"], want["params"]["forward_model"])


# ---- the safety learner's multiplier inside SGAWP ------------------------------------

def tiny(preset: str, **overrides) -> SGAWPConfig:
  """`preset` with small networks and batches (its algorithmic choices kept)."""
  p = presets.preset(preset)
  small = lambda lc: dataclasses.replace(lc, hidden=(16,), batch_size=8)
  return dataclasses.replace(
      p, task=small(p.task), safety=small(p.safety),
      curiosity=dataclasses.replace(p.curiosity, feature_dim=4, hidden=(8,)),
      **{"num_envs": 2, "updates_per_iter": 1, "learning_starts": 0, **overrides})


@pytest.fixture(scope="module")
def lagrangian_sgawp():
  from sgawp_jax.sgawp.agent import SGAWP
  cfg = tiny("safe")
  sg = SGAWP(loop.make_env("fake:PointMass"), cfg, episode_length=40, eval_episodes=1)
  return sg, jax.jit(sg.iteration), jax.jit(lambda: sg.init([0]))()


def _with_window(carry, costs, count, lam=None):
  a = carry.agent
  w = a.window.replace(costs=jnp.broadcast_to(jnp.asarray(costs, jnp.float32), a.window.costs.shape),
                       count=jnp.full_like(a.window.count, count))
  lg = a.lagrange if lam is None else a.lagrange.replace(value=jnp.full_like(a.lagrange.value, lam))
  return carry.replace(agent=a.replace(window=w, lagrange=lg))


def test_multiplier_rises_above_the_limit_and_stays_at_zero_below(lagrangian_sgawp):
  sg, it, carry = lagrangian_sgawp
  limit = sg.config.lagrange.cost_limit
  assert carry.agent.lagrange.value.shape == (1,) and float(carry.agent.lagrange.value[0]) == 0
  up, _ = it(_with_window(carry, limit + 30.0, 16))
  # First Adam step from 0 on the gradient -(J_c - d) < 0: lambda = lr.
  np.testing.assert_allclose(up.agent.lagrange.value, [sg.config.lagrange.lr], rtol=1e-4)
  down, _ = it(_with_window(carry, limit - 10.0, 16))
  np.testing.assert_array_equal(down.agent.lagrange.value, [0.0])  # projected onto >= 0
  none, _ = it(_with_window(carry, 1e3, 0, lam=0.7))  # no episode yet: NaN J_c, no step
  np.testing.assert_allclose(none.agent.lagrange.value, [0.7])


def test_pi_multiplier_adds_the_proportional_term_in_the_iteration():
  # --lagrange.kp: the lambda the iteration applies is the integral's first step plus
  # kp (J_c - d); the integral is the plain multiplier's value.
  from sgawp_jax.sgawp.agent import SGAWP
  cfg = tiny("safe")
  cfg = dataclasses.replace(cfg, lagrange=dataclasses.replace(cfg.lagrange, kp=0.01))
  sg = SGAWP(loop.make_env("fake:PointMass"), cfg, episode_length=40, eval_episodes=1)
  carry = jax.jit(lambda: sg.init([0]))()
  assert carry.agent.lagrange.integral.shape == (1,)
  up, _ = jax.jit(sg.iteration)(_with_window(carry, cfg.lagrange.cost_limit + 30.0, 16))
  np.testing.assert_allclose(up.agent.lagrange.integral, [cfg.lagrange.lr], rtol=1e-4)
  np.testing.assert_allclose(up.agent.lagrange.value, [cfg.lagrange.lr + 0.3], rtol=1e-4)


def test_multiplier_reaches_the_safety_actor_only(lagrangian_sgawp):
  _, it, carry = lagrangian_sgawp
  a, _ = it(_with_window(carry, 0.0, 0, lam=0.0))
  b, _ = it(_with_window(carry, 0.0, 0, lam=50.0))
  diff = lambda x, y: max(jax.tree.leaves(jax.tree.map(lambda u, v: float(jnp.abs(u - v).max()),
                                                       x, y)))
  assert diff(a.agent.safety.actor_params, b.agent.safety.actor_params) > 0
  assert diff(a.agent.task.actor_params, b.agent.task.actor_params) == 0
  assert diff(a.agent.safety.critic_params, b.agent.safety.critic_params) == 0


def test_paper_carry_has_no_multiplier():
  from sgawp_jax.sgawp.agent import SGAWP
  sg = SGAWP(loop.make_env("fake:PointMass"), tiny("paper"), episode_length=40)
  agent = jax.eval_shape(lambda: sg.init([0])).agent
  assert agent.lagrange is None and agent.window is None
  assert agent.safety.cost_critic_params is None


# ---- probe: reward inside the cost limit ------------------------------------------------

def _bandit_action(preset: str) -> float:
  """The safety policy's deterministic action on fake:Bandit after 200 iterations (one
  compile: `iteration` in a scan; the loop's extra programs are not needed here)."""
  from sgawp_jax.sgawp.agent import SGAWP
  cfg = tiny(preset, num_envs=8, updates_per_iter=2,
             lagrange=dataclasses.replace(SGAWPConfig().lagrange, cost_limit=1.0))
  sg = SGAWP(loop.make_env("fake:Bandit"), cfg, eval_episodes=1)
  run = jax.jit(lambda c: jax.lax.scan(lambda c, _: (sg.iteration(c)[0], None), c, None,
                                       length=200)[0])
  carry = run(jax.jit(lambda: sg.init([0]))())
  if preset != "paper":  # the limit is never exceeded: lambda stays at its init 0
    np.testing.assert_array_equal(carry.agent.lagrange.value, [0.0])
  state = jax.tree.map(lambda x: x[0], carry.agent.safety)
  return float(sg.safety_learner.act(state, jnp.ones((1, 1)), None, True)[0, 0])


def test_probe_bandit_safe_takes_the_arm_the_limit_allows():
  # Risky arm (a > 0): reward 1, cost 1 per episode; safe arm: 0.5, 0. With a cost limit
  # of 1 both arms satisfy the constraint: the paper's fixed r - c still gives up half the
  # reward (safe arm), the safe preset's multiplier stays 0 and it takes the risky arm.
  # The guided preset too (its guide, the task policy, takes the risky arm as well).
  assert _bandit_action("paper") < 0 < min(_bandit_action("safe"), _bandit_action("guided"))


# ---- the pessimistic cost critic ----------------------------------------------------------

def test_pessimistic_cost_target_is_the_max_of_two_floored_at_zero():
  from sgawp_jax.learners import common
  spec, hidden, gamma = Spec(3, 2), (8,), 0.9
  k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(3), 4)
  params = common.cost_critic_net(hidden, True).init(k1, jnp.zeros((1, 3)), jnp.zeros((1, 2)))
  target = common.cost_critic_net(hidden, True).init(k2, jnp.zeros((1, 3)), jnp.zeros((1, 2)))
  b = Transition(obs=jax.random.normal(k3, (64, 3)), action=jnp.zeros((64, 2)),
                 reward=jnp.zeros(64), cost=jnp.linspace(0, 1, 64),
                 next_obs=3 * jax.random.normal(k4, (64, 3)),
                 terminated=jnp.arange(64) % 4 == 0, truncated=jnp.zeros(64, bool),
                 policy=jnp.zeros(64, jnp.int8))
  nxt = jnp.ones((64, 2))
  q_next = np.asarray(common.cost_critic_net(hidden, True).apply(target, b.next_obs, nxt))
  assert q_next.shape == (2, 64) and (q_next.max(0) < 0).any()  # the floor matters here
  y = np.asarray(b.cost) + gamma * (1 - np.asarray(b.terminated)) * np.maximum(q_next.max(0), 0)
  _, aux = common.cost_critic_loss(params, target, hidden, b, nxt, gamma, pessimistic=True)
  np.testing.assert_allclose(aux["cost_target"], y.mean(), rtol=1e-5)
  q_actor = common.cost_q(params, hidden, b.obs, b.action, pessimistic=True)
  np.testing.assert_allclose(q_actor, common.cost_critic_net(hidden, True).apply(
      params, b.obs, b.action).max(0), rtol=1e-6)
