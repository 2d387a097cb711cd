"""The Car's wheels against objects: MJX's scene pairs objects with box proxies (it has no
cylinder-box collision); the C backend pairs the wheel cylinders themselves, as
Safety-Gym's scene collides them. A flat proxy face meets a button sphere at its equator
and holds the car where the round wheel rolls past (docs/deviations.md, row 16)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import scene as scene_lib
from conftest import make_layout

WHEELS = {"left", "right"}
PROXIES = {"left_proxy", "right_proxy"}


OBJECTS = ("vase", "gremlin", "pillar", "button", "box")


def _object_partners(m: mujoco.MjModel) -> dict[str, set[str]]:
  """Object geom -> the robot geoms it is paired with."""
  out: dict[str, set[str]] = {}
  for a, b in zip(m.pair_geom1, m.pair_geom2):
    names = sorted((m.geom(int(a)).name, m.geom(int(b)).name),
                   key=lambda n: n.startswith(OBJECTS))
    robot, obj = names
    if obj.startswith(OBJECTS) and not robot.startswith(OBJECTS) and robot != "floor":
      out.setdefault(obj, set()).add(robot)
  return out


@pytest.mark.parametrize("name", ["CarButton1", "CarGoal2", "CarPush1"])
def test_c_backend_pairs_the_wheels_and_mjx_the_proxies(name):
  cfg = envs.registry.resolve(name)
  mjx_m = mujoco.MjModel.from_xml_string(scene_lib.build_xml(cfg))
  env = envs.make(name, backend="mujoco", scene="mjx")
  c_m = env.physics.model
  for m, want, other in ((mjx_m, PROXIES, WHEELS), (c_m, WHEELS, PROXIES)):
    partners = _object_partners(m)
    assert partners, name
    for obj, geoms in partners.items():
      assert want <= geoms and not geoms & other, (obj, sorted(geoms))
  # Everything else is the same model: the same pairs, but for the two wheel names.
  swap = lambda n: {"left_proxy": "left", "right_proxy": "right"}.get(n, n)
  pairs = lambda m, f: sorted(tuple(sorted((f(m.geom(int(a)).name), f(m.geom(int(b)).name))))
                              for a, b in zip(m.pair_geom1, m.pair_geom2))
  assert pairs(mjx_m, swap) == pairs(c_m, lambda n: n)


@pytest.mark.slow
def test_a_car_driving_past_a_button_touches_it_as_in_the_original_scene(envcache):
  """Full forward with a wrong button beside the right wheel's track: the button-cost
  steps of the C backend's scene equal the original scene's within 3 (measured 36 / 3 / 27
  against 38 / 2 / 26); with the proxies the car caught on the button: 83 / 82 / 82."""
  got = {}
  for scene in ("mjx", "original"):
    c = envcache.get("CarButton1", backend="mujoco", scene=scene)
    got[scene] = []
    for bx in (0.2, 0.23, -0.22):
      lay = make_layout(c.env, robot_xy=(0.0, 0.0), robot_yaw=0.0,
                        buttons_xy=[[bx, -0.8]], goal_button=1)
      s, n = c.reset_to(jax.random.PRNGKey(0), lay), 0
      for _ in range(150):
        s = c.step(s, jnp.ones(2))
        n += float(s.metrics["cost/buttons"]) > 0
      got[scene].append(n)
  print(got)
  assert sum(got["original"]) > 20  # the set-ups do touch the button
  np.testing.assert_allclose(got["mjx"], got["original"], atol=3)
