"""Pose and sensor helpers shared by the free-body robots (Car, Doggo)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

SITE_SENSORS = (("accelerometer", 3), ("velocimeter", 3), ("gyro", 3), ("magnetometer", 3))

SITE_SENSORS_XML = """
    <accelerometer site="robot" name="accelerometer"/>
    <velocimeter site="robot" name="velocimeter"/>
    <gyro site="robot" name="gyro"/>
    <magnetometer site="robot" name="magnetometer"/>
"""


def yaw_quat(yaw: jax.Array) -> jax.Array:
  """`[..., 4]` MuJoCo (w, x, y, z) quaternions of rotations by `yaw [...]` about z."""
  return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw),
                    jnp.sin(yaw / 2)], axis=-1)


def quat_to_mat(q: jax.Array) -> jax.Array:
  """`[..., 3, 3]` rotation matrix of unit quaternions `q [..., 4]` (w, x, y, z)."""
  q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
  w, x, y, z = (q[..., i] for i in range(4))
  return jnp.stack([
      jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
      jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
      jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
  ], -2)


def free_init_qpos(qpos0: np.ndarray, xy: jax.Array, yaw: jax.Array) -> jax.Array:
  """Free root joint first: position `(x, y, z0)`, orientation `yaw` about z; the other
  joints at `qpos0` (the model's reference configuration)."""
  q = jnp.asarray(qpos0, jnp.float32)
  return q.at[:2].set(xy).at[3:7].set(yaw_quat(yaw))


def free_pose(qpos: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """`(xy, yaw, rot [2, 2])` of a free root joint (`qpos[:7]`).

  `rot` is the upper-left block of the body rotation (not orthonormal when the body is
  tilted), as Safety-Gym's `ego_xy` uses it; `yaw` is the heading of the body x axis.
  """
  mat = quat_to_mat(qpos[3:7])
  return qpos[:2], jnp.arctan2(mat[1, 0], mat[0, 0]), mat[:2, :2]
