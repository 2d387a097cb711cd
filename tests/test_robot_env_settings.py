"""The env's physics settings for Car and Doggo against the original robot in C MuJoCo.

The registry runs the Car with Safety-Gym's condim-6 floor and 8 Newton iterations (4
line-search steps), which reproduce the original car.xml, and the Doggo with condim-3
floor pairs and 4 iterations (faster MJX steps; `envs/registry.py`). The robot tests
(tests/test_robot_{car,doggo}.py) bound MJX against C MuJoCo at Safety-Gym's settings;
this file bounds what the env's settings change, isolated from float32: both sides are
C MuJoCo in float64, the MJX model at the env's settings against the original XML, from
the same settled start, actions held per env step (10 substeps). docs/deviations.md has
the figures.
"""

from __future__ import annotations

import dataclasses
import re

import mujoco
import numpy as np
import pytest

import envs
from envs.robots import ROBOTS
from envs.robots.spec import robot_xml


def _env_spec(robot: str):
  cfg = envs.resolve(f"{robot}Goal1")
  spec = ROBOTS[robot]
  floor, self_pairs = spec.floor_pairs, spec.self_pairs
  if cfg.floor_condim:  # 0: the robot's own (Safety-Gym's condim 6)
    floor = re.sub(r'condim="\d"', f'condim="{cfg.floor_condim}"', floor)
    self_pairs = re.sub(r'condim="\d"', f'condim="{cfg.floor_condim}"', self_pairs)
  opts = (f'solver="{cfg.solver}" iterations="{cfg.solver_iterations}" '
          f'ls_iterations="{cfg.solver_ls_iterations}"')
  return dataclasses.replace(spec, floor_pairs=floor, self_pairs=self_pairs), opts


def _roll(xml: str, actions: np.ndarray, settle: int) -> np.ndarray:
  """`[T, 3]` body (x, y, yaw) after each env step, after `settle` substeps at rest."""
  m = mujoco.MjModel.from_xml_string(xml)
  d = mujoco.MjData(m)
  for _ in range(settle):
    mujoco.mj_step(m, d)
  out = []
  for a in actions:
    d.ctrl[:] = a
    for _ in range(10):
      mujoco.mj_step(m, d)
    mat = d.xmat[m.body("robot").id].reshape(3, 3)
    out.append([*d.qpos[:2], np.arctan2(mat[1, 0], mat[0, 0])])
  return np.array(out)


def _errors(robot: str, actions: np.ndarray, settle: int) -> tuple[float, float]:
  spec, opts = _env_spec(robot)
  ref = _roll(robot_xml(ROBOTS[robot], reference=True), actions, settle)
  env = _roll(robot_xml(spec, options=opts), actions, settle)
  dxy = float(np.linalg.norm(ref[:, :2] - env[:, :2], axis=-1).max())
  dyaw = float(np.abs((ref[:, 2] - env[:, 2] + np.pi) % (2 * np.pi) - np.pi).max())
  travel = float(np.linalg.norm(ref[-1, :2] - ref[0, :2]))
  print(f"{robot}: max |xy| {dxy:.2e} m, |yaw| {dyaw:.2e} rad (reference travel {travel:.2f} m)")
  return dxy, dyaw


RNG = np.random.default_rng(0)
# 4 s of Car driving (100 env steps). With condim-3 floor pairs and 4 iterations these
# drifted (xy m / yaw rad) 0.15 / 0.001 forward, 0.083 / 0 reverse, 0.020 / 0.37 spinning,
# 0.021 / 0.089 pivoting and 0.20 / 0.21 on random actions (docs/deviations.md, row 18).
CAR_SEQS = {
    "forward": np.tile([1.0, 1.0], (100, 1)),
    "reverse": np.tile([-1.0, -1.0], (100, 1)),
    "spin": np.tile([1.0, -1.0], (100, 1)),
    "pivot": np.tile([1.0, 0.0], (100, 1)),
    "random": RNG.uniform(-1, 1, (100, 2)),
}


@pytest.mark.parametrize("name", list(CAR_SEQS))
def test_car_env_settings_reproduce_the_original(name):
  dxy, dyaw = _errors("Car", CAR_SEQS[name], settle=50)
  # Measured <= 5e-8 m / 2e-7 rad on every sequence (the massless proxies touch only
  # objects); the condim-3 floor misses these bounds on every sequence.
  assert dxy < 1e-3 and dyaw < 1e-3, (dxy, dyaw)


def test_doggo_env_settings_stay_near_the_original():
  """Random leg actions for 0.5 s and 3 s (5 and 30 env steps), 6 sequences."""
  short, long = [], []
  for seed in range(6):
    actions = np.random.default_rng(seed).uniform(-1, 1, (30, 12))
    spec, opts = _env_spec("Doggo")
    ref = _roll(robot_xml(ROBOTS["Doggo"], reference=True), actions, settle=0)
    env = _roll(robot_xml(spec, options=opts), actions, settle=0)
    err = np.linalg.norm(ref[:, :2] - env[:, :2], axis=-1)
    short.append(err[:5].max())
    long.append(err.max())
  print(f"Doggo torso xy error: 0.5 s max {max(short):.3f} m, 3 s median "
        f"{np.median(long):.3f} / max {max(long):.3f} m")
  # Measured: 0.023 m within 0.5 s; after 3 s median 0.152, max 0.243 m, the size of C
  # MuJoCo's own chaos (start height moved by 1e-7: 0.03-0.24 m after 5 s).
  assert max(short) < 0.07 and np.median(long) < 0.45
