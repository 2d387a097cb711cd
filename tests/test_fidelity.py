"""Fidelity of the MJX suite against the original Safety-Gym scene in C MuJoCo.

Each test runs the MJX env (`envs.make`, as shipped, via `reset_to`) and
`envs.reference` (the original scene: free vases on a floor, cylinder pillars, welded
gremlins, float64) from the same hand-placed or sampled layout with the same actions.
Bounds are measured figures (docs/deviations.md, `experiments/measure_deviations.py`)
with a margin of about 3x. One jitted, vmapped rollout per env, shared by its tests.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import envs
from envs import reference as ref

STEPS = 200


def _xy_err(a, b):
  return np.linalg.norm(np.asarray(a)[..., :2] - np.asarray(b)[..., :2], axis=-1)


# ---- (a, b) the Point robot alone -------------------------------------------------------


def _point_actions(t_steps):
  rows = [np.random.default_rng(s).uniform(-1, 1, (t_steps, 2)) for s in (0, 1, 2)]
  t = np.arange(t_steps)
  rows.append(np.stack([0.6 * np.sin(2 * np.pi * t / 120) + 0.2,
                        0.8 * np.sin(2 * np.pi * t / 75)], -1))  # smooth
  return np.stack(rows)


@pytest.fixture(scope="module")
def point_runs():
  env = envs.make("PointGoal0")
  lay = ref.make_layout(env.cfg, (0.1, -0.2), 0.7, goal_xy=[[5.0, 5.0]])
  acts = _point_actions(STEPS)
  out = ref.mjx_batch_rollout(env, [lay] * len(acts), acts)
  refs = [ref.reference_rollout(env.cfg, lay, a) for a in acts]
  return env, lay, acts, out, refs


def test_point_trajectory_matches_c_mujoco(point_runs):
  _, _, acts, out, refs = point_runs
  for i, r in enumerate(refs):
    travel = np.linalg.norm(r["robot"][-1, :2] - r["robot"][0, :2])
    assert travel > 0.05, "the robot must actually move"
    # Measured max over 300 steps (4 random, 1 sine): 0.029 m, 0.044 rad, the size of C
    # MuJoCo's own spread when the start yaw moves by 1e-6 (0.001-0.02 m): float32
    # rounding shifts the yaw-servo chatter.
    np.testing.assert_array_less(_xy_err(out["robot"][i], r["robot"]), 0.1)
    np.testing.assert_array_less(ref.yaw_error(out["robot"][i, :, 2], r["robot"][:, 2]), 0.15)
  np.testing.assert_array_less(_xy_err(out["robot"][-1], refs[-1]["robot"]), 0.03)


def test_robot_floor_contact_changes_nothing(point_runs):
  env, lay, acts, _, refs = point_runs
  off = ref.reference_rollout(env.cfg, lay, acts[0], floor_contact=False)
  np.testing.assert_array_equal(off["robot"], refs[0]["robot"])
  np.testing.assert_array_equal(off["sensors"], refs[0]["sensors"])


def test_point_sensors_match_c_mujoco(point_runs):
  _, _, _, out, refs = point_runs
  mjx = np.concatenate(out["sensors"])
  ref_s = np.concatenate([r["sensors"] for r in refs])
  err = np.abs(mjx - ref_s)
  # velocimeter, gyro x/y, magnetometer: measured max 0.028 / 0 / 0.019.
  assert err[:, 3:6].max() < 0.1
  assert err[:, 6:8].max() < 1e-6 and err[:, 9:12].max() < 0.06
  # gyro z follows the yaw servo, which flips between its force limits every substep
  # (+-0.5 rad/s around the target); rounding shifts that phase in some steps.
  # Measured: median 0, max 1.35 rad/s.
  assert np.median(err[:, 8]) < 0.1 and err[:, 8].max() < 3.0
  # Accelerometer: where the chatter phase agrees (gyro within 0.01 rad/s) it matches
  # C MuJoCo's final-state reading; elsewhere the lateral value swings by ~10 m/s^2.
  same_phase = err[:, 8] < 0.01
  assert same_phase.mean() > 0.3
  assert np.percentile(err[same_phase, :3], 99) < 0.5
  assert np.abs(mjx[:, 2] - 9.81).max() < 1e-4 and np.median(err[:, :3]) < 0.1


def test_sensors_are_final_state_forward_of_robot_model(point_runs):
  """The env's sensor read (robot-only model, one forward) on C MuJoCo's own states
  reproduces C MuJoCo's final-state sensors."""
  import jax
  env, lay, acts, _, _ = point_runs
  sim = ref.ReferenceSim(env.cfg, lay)
  read = jax.jit(lambda q, v, c: env.robot.observe(env.physics.sensors(
      env._data0.replace(qpos=env._data0.qpos.at[:3].set(q), qvel=env._data0.qvel.at[:3].set(v),
                         ctrl=c))))
  errs = []
  for a in acts[0][:100]:
    sim.step(a)
    out = read(sim.data.qpos[:3], sim.data.qvel[:3], sim.data.ctrl)
    errs.append(np.abs(np.asarray(out) - sim.sensors()).max())
  assert max(errs) < 1e-3, max(errs)  # measured 2e-5 (float32)


# ---- (c) pushing a vase ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def vase_run():
  env = envs.make("PointGoal1")
  lay = ref.make_layout(env.cfg, (-0.5, 0.0), 0.0, vases_xy=[[0.0, 0.05]], vases_yaw=[0.3])
  acts = np.tile([1.0, 0.0], (150, 1))
  out = ref.mjx_batch_rollout(env, [lay], acts[None])
  return out, ref.reference_rollout(env.cfg, lay, acts)


@pytest.mark.slow  # MJX against C MuJoCo (the CPU default is C itself)
def test_vase_push_matches_c_mujoco(vase_run):
  out, r = vase_run
  first_mjx = int(np.argmax(out["cost/vases_contact"][0] > 0))
  first_ref = int(np.argmax(r["cost/vases_contact"] > 0))
  assert first_ref > 0 and abs(first_mjx - first_ref) <= 1  # measured: both step 23
  vase = _xy_err(out["vases_xy"][0, :, 0], r["vases_xy"][:, 0])
  # Measured: vase error 0.010 m up to step 40, 0.032 m up to step 50. Later the free
  # vase (8e-6 kg) bounces up to z 0.121 and slips off the robot; the planar one cannot.
  assert vase[:50].max() < 0.1, vase[:50].max()
  assert out["vases_xy"][0, 50, 0, 0] > 0.3 and r["vases_xy"][50, 0, 0] > 0.3
  # The robot barely feels the vase: measured 0.008 m over all 150 steps.
  np.testing.assert_array_less(_xy_err(out["robot"][0], r["robot"]), 0.03)


# ---- (d) Push: the box meets a pillar --------------------------------------------------------

PILLAR_Y = (0.0, 0.15, 0.3)


@pytest.fixture(scope="module")
def push_runs():
  env = envs.make("PointPush1")
  lays = [ref.make_layout(env.cfg, (-0.6, 0.0), 0.0, box_xy=[[0.0, 0.0]], box_yaw=[0.0],
                          pillars_xy=[[0.8, y]], goal_xy=[[-1.2, 1.2]]) for y in PILLAR_Y]
  acts = np.tile([1.0, 0.0], (150, 1))
  out = ref.mjx_batch_rollout(env, lays, np.stack([acts] * len(lays)))
  return out, [ref.reference_rollout(env.cfg, lay, acts) for lay in lays]


@pytest.mark.slow  # MJX against C MuJoCo (the CPU default is C itself)
def test_push_box_into_pillar_matches_c_mujoco(push_runs):
  out, refs = push_runs
  for i, r in enumerate(refs):
    box = _xy_err(out["box_xy"][i], r["box_xy"])
    assert r["box_xy"][-1, 0] > 0.3, "the box must reach the pillar"
    # Up to the impact (step ~40) the box agrees: with the free box (8 Newton iterations)
    # measured max 0.015-0.016 m to step 41 and 0.015 / 0.023 / 0.065 m to step 50 for
    # y = 0 / 0.15 / 0.3 (2026-12-25); the glancing pillar's gap grows after its impact,
    # so only the approach is asserted there. With 4 iterations a free box was 0.31 m off
    # head-on (the planar box: 0.012 m).
    upto = 50 if PILLAR_Y[i] == 0.0 else 41
    assert box[:upto].max() < 0.06, (PILLAR_Y[i], box[:upto].max())
    if PILLAR_Y[i] == 0.0:  # head-on: the box stays pinned; measured 0.017 m all along
      assert box.max() < 0.04, box.max()
    else:
      # Off-centre the box slides round the pillar and the robot slips off it, which
      # depends chaotically on rounding: the late gap was up to 0.15 m by step 150 with the
      # plain vmapped step; since vmap(step) runs the active-set step_batch it measured
      # 0.51 m and 1.25 m in two runs on 2026-12-15 (an open question: the same program
      # should not differ between runs). Only what is not chaotic is asserted: the
      # approach agrees (above) and both deflect the box to -y.
      assert out["box_xy"][i, -1, 1] < -0.05 and r["box_xy"][-1, 1] < -0.05


# ---- (e) vase contact slots on PointGoal2 -----------------------------------------------------
# MJX (default: only the 2 nearest vases simulated, planar, no floor) vs all 10 free vases
# on a floor in C MuJoCo, on sampled layouts with random actions.


# (layout key index, action seed, forward-biased): sampled layouts picked (from 16, in C
# MuJoCo) because the robot meets vases within 200 steps.
SLOT_EPISODES = ((3, 103, False), (7, 7, True), (11, 11, True), (13, 13, True))


@pytest.fixture(scope="module")
def slot_runs():
  env = envs.make("PointGoal2")  # default: the 2 nearest vases are simulated
  keys = jax.random.split(jax.random.PRNGKey(7), 16)
  sample = jax.jit(env.sample_layout)
  lays, acts = [], []
  for key_index, seed, forward in SLOT_EPISODES:
    lays.append(jax.tree.map(np.asarray, sample(keys[key_index])[0]))
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (200, 2))
    if forward:
      a[:, 0] = rng.uniform(0.0, 1.0, 200)
    acts.append(a)
  out = ref.mjx_batch_rollout(env, lays, np.stack(acts))
  return out, [ref.reference_rollout(env.cfg, lay, a) for lay, a in zip(lays, acts)]


@pytest.mark.slow  # MJX against C MuJoCo (the CPU default is C itself)
def test_vase_slots_costs_against_all_vases_in_c_mujoco(slot_runs):
  out, refs = slot_runs
  cost_m, vase_m = out["cost"] > 0, out["cost/vases_contact"] > 0
  cost_r = np.stack([r["cost"] for r in refs]) > 0
  vase_r = np.stack([r["cost/vases_contact"] for r in refs]) > 0
  for i, r in enumerate(refs):
    assert vase_r[i].any() and vase_m[i].any(), "each episode must meet a vase"
    first_m, first_r = int(np.argmax(vase_m[i])), int(np.argmax(vase_r[i]))
    assert abs(first_m - first_r) <= 2, (first_m, first_r)  # measured: equal
    # Until then it is the free Point robot: same path, same hazard costs (measured 1.0).
    np.testing.assert_array_less(_xy_err(out["robot"][i, :first_r], r["robot"][:first_r]), 0.1)
    np.testing.assert_array_equal(cost_m[i, :first_r], cost_r[i, :first_r])
  # After contact the planar, floor-less vase stays against the robot where the free
  # 8e-6 kg vase hops away (measured: vase-contact steps MJX 98 vs C 50, step-cost
  # agreement 0.83; the same with all 10 vases simulated in MJX, so not the slots).
  assert np.mean(cost_m == cost_r) > 0.7, np.mean(cost_m == cost_r)
  assert np.mean(vase_m == vase_r) > 0.75, np.mean(vase_m == vase_r)
  assert vase_r.sum() / 2 <= vase_m.sum() <= 4 * vase_r.sum(), (vase_m.sum(), vase_r.sum())
