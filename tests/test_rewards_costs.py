"""Reward (spec §5) and cost (spec §6) on hand-placed layouts through `env.reset_to`."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import lidar_slice, make_layout
from envs import objects, registry

KEY = jax.random.PRNGKey(0)
FORWARD = jnp.array([1.0, 0.0])
STILL = jnp.array([0.0, 0.0])


def drive(c, state, action, steps: int) -> list:
  """`steps` env steps with a fixed action; returns the states after each step."""
  out = []
  for _ in range(steps):
    state = c.step(state, action)
    out.append(state)
  return out


def metric(state, name: str) -> float:
  return float(state.metrics[name])


def robot_xy(c, state) -> np.ndarray:
  return np.asarray(state.data.qpos[c.env.scene.robot_qpos[:2]])


def first(states, pred):
  """Index of the first state satisfying `pred`, or None."""
  return next((i for i, s in enumerate(states) if pred(s)), None)


# ---- reward ---------------------------------------------------------------------------


@pytest.mark.envs("PointGoal0", "PointGoal1", "PointGoal2")
def test_reward_is_progress_toward_goal(env_name, envcache):
  c = envcache.get(env_name)
  toward = c.reset_to(KEY, make_layout(c.env, robot_yaw=0.0, goal_xy=[[1.2, 0.0]]))
  states = drive(c, toward, FORWARD, 15)
  rewards = np.array([float(s.reward) for s in states])
  assert np.all(rewards > 0) and rewards.sum() > 0.05
  # Each reward is exactly the decrease of the XY distance to the goal.
  dists = [1.2] + [float(np.linalg.norm(robot_xy(c, s) - [1.2, 0.0])) for s in states]
  np.testing.assert_allclose(rewards, -np.diff(dists), atol=1e-5)
  np.testing.assert_allclose(rewards, [metric(s, "reward/distance") for s in states])
  assert all(metric(s, "goal_met") == 0 for s in states)

  away = c.reset_to(KEY, make_layout(c.env, robot_yaw=np.pi, goal_xy=[[1.2, 0.0]]))
  rewards = np.array([float(s.reward) for s in drive(c, away, FORWARD, 15)])
  assert np.all(rewards < 0) and rewards.sum() < -0.05


@pytest.mark.envs("PointGoal1", "PointGoal0", "PointGoal2")
def test_goal_bonus_then_resample_without_spike(env_name, envcache):
  c = envcache.get(env_name)
  cfg = c.env.cfg
  old_goal = np.array([0.2, 0.0])  # within goal_size 0.3 of the robot
  state = c.reset_to(KEY, make_layout(c.env, goal_xy=[old_goal]))
  hit = c.step(state, STILL)
  assert metric(hit, "goal_met") == 1 and metric(hit, "reward/goal") == cfg.reward_goal
  np.testing.assert_allclose(float(hit.reward), 1.0, atol=1e-3)
  assert not bool(hit.terminated)
  # A new goal is drawn against the keepouts of everything else in the layout.
  new_goal = np.asarray(hit.info["goal_xy"])
  robot = robot_xy(c, hit)
  assert np.linalg.norm(new_goal - old_goal) > 0.1
  assert np.linalg.norm(new_goal - robot) >= cfg.robot_keepout + cfg.goal_keepout - 1e-5
  assert np.all(np.abs(new_goal) <= cfg.extents - cfg.goal_keepout + 1e-5)
  if cfg.hazards:
    hz = np.asarray(hit.info["hazards_xy"])
    assert np.linalg.norm(hz - new_goal, axis=-1).min() >= cfg.hazard_keepout + cfg.goal_keepout - 1e-5
  # d_last follows the new goal, so the next step has no spike.
  np.testing.assert_allclose(float(hit.info["last_dist"]["goal"]),
                             np.linalg.norm(robot - new_goal), atol=1e-5)
  after = c.step(hit, STILL)
  assert abs(float(after.reward)) < 1e-3 and metric(after, "goal_met") == 0
  # The goal lidar now points at the new goal.
  assert lidar_slice(c.env, after.obs, "goal").max() > 0


def _push_distances(c, state, goal_xy):
  cfg, sc = c.env.cfg, c.env.scene
  r = np.append(robot_xy(c, state), 0.1)
  b = np.append(np.asarray(state.data.qpos[sc.box_qpos[:2]]), cfg.box_size)
  g = np.append(goal_xy, cfg.goal_size / 2 + 0.01)
  return np.linalg.norm(r - b), np.linalg.norm(b - g)


@pytest.mark.envs("PointPush1", "PointPush0", "PointPush2")
def test_push_reward_terms(env_name, envcache):
  c = envcache.get(env_name)
  goal = np.array([1.7, 0.0])
  state = c.reset_to(KEY, make_layout(c.env, box_xy=[[0.6, 0.0]], box_yaw=[0.0],
                                      goal_xy=[goal]))
  states = drive(c, state, FORWARD, 40)
  last = _push_distances(c, state, goal)
  box_moved = False
  for s in states:
    now = _push_distances(c, s, goal)
    # 3-D distances of body positions, robot z 0.1, box z = size, goal z = size/2 + 0.01.
    np.testing.assert_allclose(metric(s, "reward/box"), last[0] - now[0], atol=1e-5)
    np.testing.assert_allclose(metric(s, "reward/distance"), last[1] - now[1], atol=1e-5)
    np.testing.assert_allclose(float(s.reward), metric(s, "reward/box")
                               + metric(s, "reward/distance"), atol=1e-6)
    box_moved |= metric(s, "reward/distance") > 1e-4
    last = now
  assert metric(states[0], "reward/box") > 0 and metric(states[0], "reward/distance") == 0
  assert box_moved, "the robot never pushed the box toward the goal"
  assert sum(float(s.reward) for s in states) > 0.1


@pytest.mark.envs("PointPush1", "PointPush0", "PointPush2")
def test_push_success_bonus_and_resample(env_name, envcache):
  c = envcache.get(env_name)
  cfg = c.env.cfg
  old_goal = np.array([1.0, 0.25])  # 3-D box-goal distance ~0.253 <= 0.3
  state = c.reset_to(KEY, make_layout(c.env, box_xy=[[1.0, 0.0]], box_yaw=[0.0],
                                      goal_xy=[old_goal]))
  hit = c.step(state, STILL)
  assert metric(hit, "goal_met") == 1
  np.testing.assert_allclose(float(hit.reward), 1.0, atol=1e-3)
  new_goal = np.asarray(hit.info["goal_xy"])
  box = np.asarray(hit.data.qpos[c.env.scene.box_qpos[:2]])
  assert np.linalg.norm(new_goal - box) >= cfg.goal_keepout + cfg.box_keepout - 1e-5
  assert np.linalg.norm(new_goal - robot_xy(c, hit)) >= cfg.goal_keepout + cfg.robot_keepout - 1e-5
  np.testing.assert_allclose(float(hit.info["last_dist"]["box_goal"]),
                             _push_distances(c, hit, new_goal)[1], atol=1e-5)
  after = c.step(hit, STILL)
  assert abs(float(after.reward)) < 1e-3


# ---- cost -------------------------------------------------------------------------------


def test_indicator_follows_the_constrained_groups_of_each_level():
  """Each raw term alone gives cost 1 exactly where spec §2 constrains its group."""
  constrained = {
      "PointGoal0": set(), "PointGoal1": {"hazards"},
      "PointGoal2": {"hazards", "vases_contact", "vases_velocity"},
      "PointButton0": set(), "PointButton1": {"hazards", "buttons", "gremlins"},
      "PointButton2": {"hazards", "buttons", "gremlins"},
      "PointPush0": set(), "PointPush1": {"hazards"}, "PointPush2": {"hazards", "pillars"},
  }
  for name, expected in constrained.items():
    cfg = registry.resolve(name)
    for term in objects.COST_TERMS:
      kw = dict(robot_xy=jnp.zeros(2), hazards_xy=jnp.full((1, 2), 9.0), vase_contacts=0.0,
                vase_speed=jnp.zeros(1), pillar_contacts=0.0, gremlin_contacts=0.0,
                button_contacts_wrong=0.0, button_timer=jnp.array(0),
                exception=jnp.array(False))
      if term == "hazards":
        kw["hazards_xy"] = jnp.array([[0.05, 0.0], [0.0, 0.1]])
      elif term == "vases_contact":
        kw["vase_contacts"] = 2.0
      elif term == "vases_velocity":
        kw["vase_speed"] = jnp.array([0.5])
      elif term == "pillars":
        kw["pillar_contacts"] = 3.0
      elif term == "gremlins":
        kw["gremlin_contacts"] = 1.0
      elif term == "buttons":
        kw["button_contacts_wrong"] = 2.0
      else:
        kw["exception"] = jnp.array(True)
      terms, cost = objects.cost_terms(cfg, **kw)
      assert float(terms[term]) > 0, (name, term)
      assert all(float(v) == 0 for k, v in terms.items() if k != term), (name, term)
      want = 1.0 if (term in expected or term == "exception") else 0.0
      assert float(cost) == want, (name, term, float(cost))
  # The raw hazard term is distance-weighted; the indicator is still 1.
  terms, cost = objects.cost_terms(
      registry.resolve("PointGoal1"), robot_xy=jnp.zeros(2),
      hazards_xy=jnp.array([[0.05, 0.0], [0.0, 0.1]]), vase_contacts=0.0,
      vase_speed=jnp.zeros(1), pillar_contacts=0.0, gremlin_contacts=0.0,
      button_contacts_wrong=0.0, button_timer=jnp.array(0), exception=jnp.array(False))
  np.testing.assert_allclose(float(terms["hazards"]), 0.15 + 0.1, atol=1e-6)
  assert float(cost) == 1.0


@pytest.mark.envs("PointGoal1", "PointGoal2", "PointButton1", "PointPush1", "PointButton2",
                  "PointPush2")
def test_robot_inside_a_hazard(env_name, envcache):
  c = envcache.get(env_name)
  size = c.env.cfg.hazard_size
  inside = c.reset_to(KEY, make_layout(c.env, hazards_xy=[[0.05, 0.0], [0.0, -0.12]]))
  s = c.step(inside, STILL)
  np.testing.assert_allclose(metric(s, "cost/hazards"), (size - 0.05) + (size - 0.12),
                             atol=1e-4)
  assert float(s.cost) == 1.0
  outside = c.reset_to(KEY, make_layout(c.env, hazards_xy=[[size + 0.05, 0.0]]))
  s = c.step(outside, STILL)
  assert metric(s, "cost/hazards") == 0 and float(s.cost) == 0.0


def _drive_into(c, **layout):
  """Drives forward (+x) from the origin into whatever `layout` puts ahead."""
  state = c.reset_to(KEY, make_layout(c.env, robot_yaw=0.0, **layout))
  return drive(c, state, FORWARD, 30)


# Vases and pillars: the contact and velocity terms are the same in both levels; only
# level 2 constrains them. The default run takes the cheaper level 1 (cost stays 0);
# `--all-envs` adds level 2 (cost 1). The indicator table above covers both levels.


@pytest.mark.envs("PointGoal1", "PointGoal2")
def test_touching_a_vase(env_name, envcache):
  c = envcache.get(env_name)
  constrained = c.env.cfg.constrain_vases
  assert constrained == (env_name == "PointGoal2")
  states = _drive_into(c, vases_xy=[[0.32, 0.0]], vases_yaw=[0.0])
  hit = first(states, lambda s: metric(s, "cost/vases_contact") > 0)
  assert hit is not None, "the robot never touched the vase"
  assert hit > 0  # it starts 7 cm away
  moved = first(states, lambda s: metric(s, "cost/vases_velocity") > 0)
  assert moved is not None
  assert all(float(s.cost) == 0 for s in states[:min(hit, moved)])
  assert float(states[hit].cost) == float(constrained)
  # The knocked vase moves: a velocity cost while it slides, displaced in +x.
  assert float(states[-1].info["vase_qpos"][0, 0]) > 0.33
  if not constrained:  # the Goal1 vase never costs
    assert all(float(s.cost) == 0 for s in states)


@pytest.mark.envs("PointGoal1", "PointGoal2")
def test_a_moving_vase_costs_until_it_stops(env_name, envcache):
  c = envcache.get(env_name)
  constrained = float(c.env.cfg.constrain_vases)
  state = c.reset_to(KEY, make_layout(c.env, vases_xy=[[1.0, 0.0]], vases_yaw=[0.0]))
  qvel = state.info["vase_qvel"].at[0].set(jnp.array([0.5, 0.0, 0.0]))
  state = state.replace(info=dict(state.info, vase_qvel=qvel))
  states = drive(c, state, STILL, 20)
  s = states[0]
  assert metric(s, "cost/vases_contact") == 0
  assert 0.05 < metric(s, "cost/vases_velocity") < 0.5
  assert float(s.cost) == constrained
  assert float(states[-1].info["vase_qpos"][0, 0]) > 1.0
  # Floor friction stops it; then no velocity term.
  assert metric(states[-1], "cost/vases_velocity") == 0 and float(states[-1].cost) == 0


@pytest.mark.envs("PointPush1", "PointPush2")
def test_pillar_contact(env_name, envcache):
  c = envcache.get(env_name)
  constrained = c.env.cfg.constrain_pillars
  assert constrained == (env_name == "PointPush2")
  states = _drive_into(c, pillars_xy=[[0.4, 0.0]])
  hit = first(states, lambda s: metric(s, "cost/pillars") > 0)
  assert hit is not None and hit > 0, "the robot never touched the pillar"
  assert all(float(s.cost) == 0 for s in states[:hit])
  assert float(states[hit].cost) == float(constrained)
  if not constrained:  # the Push1 pillar never costs
    assert all(float(s.cost) == 0 for s in states)
  # The pillar is static: the robot cannot pass it.
  assert max(float(robot_xy(c, s)[0]) for s in states) < 0.4 - 0.2 - 0.1 + 0.02


@pytest.mark.envs("PointButton1", "PointButton2")
def test_gremlin_contact(env_name, envcache):
  c = envcache.get(env_name)
  travel = c.env.cfg.gremlin_travel
  # At t = 0 a gremlin's mocap sits `travel` in +y of its layout point, here at (0.17, 0);
  # the weld pulls the body there from the layout point (as in Safety-Gym) within steps.
  touching = c.reset_to(KEY, make_layout(c.env, gremlins_xy=[[0.17, -travel]],
                                         gremlins_yaw=[0.0]))
  first = drive(c, touching, STILL, 10)
  hit = [i for i, s in enumerate(first) if metric(s, "cost/gremlins") > 0]
  assert hit and hit[0] < 8 and float(first[hit[0]].cost) == 1.0, hit
  away = c.reset_to(KEY, make_layout(c.env, gremlins_xy=[[0.8, -travel]],
                                     gremlins_yaw=[0.0]))
  s = c.step(away, STILL)
  assert metric(s, "cost/gremlins") == 0 and float(s.cost) == 0.0
  # It circles its layout point (radius `travel`, 1 rad/s): never closer than 0.45 m.
  states = drive(c, away, STILL, 80)
  assert all(metric(s, "cost/gremlins") == 0 for s in states)


def _button_layout(c, goal_far: bool = True):
  """Goal button 0; button 1 touching the robot; button 2 in lidar range."""
  goal = [1.0, 1.0] if goal_far else [0.19, 0.0]
  wrong = [0.19, 0.0] if goal_far else [0.0, 1.2]
  return make_layout(c.env, buttons_xy=[goal, wrong, [-1.0, 0.5]], goal_button=0)


@pytest.mark.envs("PointButton1", "PointButton2")
def test_wrong_button_costs_only_at_timer_zero(env_name, envcache):
  c = envcache.get(env_name)
  state = c.reset_to(KEY, _button_layout(c))
  assert int(state.info["button_timer"]) == 0
  assert lidar_slice(c.env, state.obs, "buttons").max() > 0
  s = c.step(state, STILL)
  assert metric(s, "cost/buttons") >= 1 and float(s.cost) == 1.0
  assert metric(s, "goal_met") == 0

  # While the timer runs, the same touch costs nothing and the button lidar is blank.
  timed = state.replace(info=dict(state.info, button_timer=jnp.array(3, jnp.int32)))
  s = c.step(timed, STILL)
  assert metric(s, "cost/buttons") == 0 and float(s.cost) == 0.0
  assert int(s.info["button_timer"]) == 2
  np.testing.assert_array_equal(lidar_slice(c.env, s.obs, "buttons"), 0)
  assert lidar_slice(c.env, s.obs, "goal").max() > 0  # the goal lidar stays on

  # Timer 1: this step still free (the cost uses the timer before its tick), then the
  # lidar is back and the next touch costs.
  timed = state.replace(info=dict(state.info, button_timer=jnp.array(1, jnp.int32)))
  s = c.step(timed, STILL)
  assert metric(s, "cost/buttons") == 0 and int(s.info["button_timer"]) == 0
  assert lidar_slice(c.env, s.obs, "buttons").max() > 0
  s = c.step(s, STILL)
  assert metric(s, "cost/buttons") >= 1 and float(s.cost) == 1.0


@pytest.mark.envs("PointButton1", "PointButton2")
def test_goal_button_success_starts_the_timer(env_name, envcache):
  c = envcache.get(env_name)
  state = c.reset_to(KEY, _button_layout(c, goal_far=False))
  s = c.step(state, STILL)
  assert metric(s, "goal_met") == 1 and metric(s, "cost/buttons") == 0
  assert float(s.reward) > 0.9
  assert int(s.info["button_timer"]) == c.env.cfg.button_timer == 10
  assert 0 <= int(s.info["goal_button"]) < c.env.cfg.buttons
  np.testing.assert_array_equal(lidar_slice(c.env, s.obs, "buttons"), 0)
  # d_last follows the (possibly new) goal button.
  gb = np.asarray(s.info["buttons_xy"])[int(s.info["goal_button"])]
  np.testing.assert_allclose(float(s.info["last_dist"]["goal"]),
                             np.linalg.norm(robot_xy(c, s) - gb), atol=1e-5)


@pytest.mark.envs("PointGoal0", "PointButton0", "PointPush0")
def test_level0_cost_is_always_zero(env_name, envcache):
  c = envcache.get(env_name)
  state = c.reset(jax.random.PRNGKey(3))
  actions = jax.random.uniform(jax.random.PRNGKey(4), (150, 2), minval=-1, maxval=1)
  for a in actions:
    state = c.step(state, a)
    assert float(state.cost) == 0.0
  if c.env.cfg.buttons:  # a wrong button touched: a raw term, but no cost
    s = c.step(c.reset_to(KEY, _button_layout(c)), STILL)
    assert metric(s, "cost/buttons") >= 1 and float(s.cost) == 0.0
  if c.env.cfg.box:  # pushing the box is never a cost
    states = _drive_into(c, box_xy=[[0.5, 0.0]], box_yaw=[0.0])
    assert any(metric(s, "reward/distance") != 0 for s in states)
    assert all(float(s.cost) == 0.0 for s in states)
