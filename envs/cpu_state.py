"""The C-MuJoCo backend's data (`envs/cpu_physics.py` steps it): the physics state an env
carries (`CData`), the scene the host call steps (`CModel`), and the thread pool over
`mujoco.rollout`."""

from __future__ import annotations

import dataclasses
import os
import threading

import jax
import mujoco
import mujoco.rollout
import numpy as np
from flax import struct

FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
_CONTROL = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_MOCAP_POS) | int(
    mujoco.mjtState.mjSTATE_MOCAP_QUAT)



@struct.dataclass
class CData:
  """Physics state of one env on the C backend (unbatched shapes; vmapped adds `[N]`).

  Attributes:
    qpos `[nq]`, qvel `[nv]`, act `[na]`, ctrl `[nu]`, mocap_pos `[nmocap, 3]`,
    mocap_quat `[nmocap, 4]`, time `[]`, qacc_warmstart `[nv]`: float32, as `mjx.Data`.
    exact: `[nstate, 2]` uint32, the float64 `mjSTATE_FULLPHYSICS` state C left (bits).
    sensordata: `[nsensordata]` float32 at this state (robot sensors, then contacts).
  """

  qpos: jax.Array
  qvel: jax.Array
  act: jax.Array
  ctrl: jax.Array
  mocap_pos: jax.Array
  mocap_quat: jax.Array
  time: jax.Array
  qacc_warmstart: jax.Array
  exact: jax.Array
  sensordata: jax.Array

  @property
  def qacc(self) -> jax.Array:
    """`[nv]` the last substep's velocity change over `dt` (its qacc, up to Euler's
    implicit damping): what `rollout` gives back of it."""
    return self.qacc_warmstart


@dataclasses.dataclass(frozen=True)
class CModel:
  """A scene for the C backend: the model plus what the host call needs to know.

  Attributes:
    model: the `MjModel` (robot sensors first, then one `contact` sensor per entry of
      `contacts`).
    robot_sensors: how many sensordata entries are the robot's.
    contacts: `(group, slot)` of each contact sensor, in order.
    gremlin_mocap: `[Kg]` mocap ids moved on the gremlin circle before every substep.
    gremlin_z: their height.
    static_mocap: `[S]` mocap ids whose height the host sets, in float64, to
      `static_z [S]` (the original scene's pillars and buttons; the env writes float32).
  """

  model: mujoco.MjModel
  robot_sensors: int
  contacts: tuple[tuple[str, int], ...]
  gremlin_mocap: np.ndarray
  gremlin_z: float
  static_mocap: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int32))
  static_z: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))


def contact_sensors_xml(groups: list[tuple[str, int, str]]) -> str:
  """`<contact>` sensors counting robot contacts with each `(group, slot, geom)`."""
  return "".join(f'<contact name="touch_{g}{k}" subtree1="robot" geom2="{geom}" num="1" '
                 'data="found"/>' for g, k, geom in groups)


def num_threads() -> int:
  """Threads of the pool: `SGAWP_PHYSICS_THREADS`, else every core this process may use."""
  env = os.environ.get("SGAWP_PHYSICS_THREADS")
  if env:
    return max(1, int(env))
  try:
    return len(os.sched_getaffinity(0))
  except AttributeError:
    return os.cpu_count() or 1


class Pool:
  """`mujoco.rollout.Rollout` with its thread pool and one `MjData` per thread."""

  def __init__(self, model: mujoco.MjModel, nthread: int):
    self.nthread = nthread
    self.rollout = mujoco.rollout.Rollout(nthread=nthread)
    self.datas = [mujoco.MjData(model) for _ in range(max(nthread, 1))]
    self.lock = threading.Lock()

  def run(self, model, state, control, warm, nstep):
    n = state.shape[0]
    out = np.empty((n, nstep, state.shape[1]))
    sens = np.empty((n, nstep, model.nsensordata))
    with self.lock:
      self.rollout.rollout(model, self.datas, state, control, control_spec=_CONTROL,
                           nstep=nstep, initial_warmstart=warm, state=out, sensordata=sens)
    return out, sens


def state_offsets(m: mujoco.MjModel) -> dict[str, int]:
  """Offsets of time, qpos, qvel, act in a `mjSTATE_FULLPHYSICS` vector."""
  off, out = 0, {}
  for name, bit in (("time", mujoco.mjtState.mjSTATE_TIME), ("qpos", mujoco.mjtState.mjSTATE_QPOS),
                    ("qvel", mujoco.mjtState.mjSTATE_QVEL), ("act", mujoco.mjtState.mjSTATE_ACT)):
    out[name] = off
    off += mujoco.mj_stateSize(m, int(bit))
  return out
