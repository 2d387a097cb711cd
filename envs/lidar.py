"""Safety-Gym pseudo-lidar (spec §4): object centres, no occlusion, linear range, aliasing.

Bin `i` of `num_bins` covers the ego angle `[2*pi*i/B, 2*pi*(i+1)/B)`, measured from
the robot's body +x axis counter-clockwise. An object at ego distance `d` reads
`s = max(0, D - d) / D` (`D = max_dist`, 3 m in the suite) in its bin `k`, and with
aliasing `alpha * s` in bin `k+1` and `(1 - alpha) * s` in bin `k-1`, where
`alpha = (angle - k*bin) / bin`. Each bin keeps the max over objects. Readings lie in
[0, 1]; 1 means the object is at the robot centre.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def pseudo_lidar(robot_xy: jax.Array, robot_rot: jax.Array, objects_xy: jax.Array, *,
                 num_bins: int = 16, max_dist: float = 3.0, alias: bool = True,
                 mask: jax.Array | None = None) -> jax.Array:
  """One group's lidar.

  Args:
    robot_xy: `[2]` robot body position.
    robot_rot: `[2, 2]` the XY block of the robot body rotation (world-from-body).
    objects_xy: `[n, 2]` object centres (z ignored, as in Safety-Gym).
    num_bins: number of bins.
    max_dist: range `D`; beyond it the reading is 0.
    alias: spread each reading into the two neighbouring bins.
    mask: optional `[n]` bool; False entries are ignored.

  Returns:
    `[num_bins]` float32 readings.
  """
  if objects_xy.shape[0] == 0:
    return jnp.zeros((num_bins,), jnp.float32)
  rel = (objects_xy - robot_xy) @ robot_rot  # == R^T p for each row p
  dist = jnp.linalg.norm(rel, axis=-1)
  angle = jnp.mod(jnp.arctan2(rel[:, 1], rel[:, 0]), 2 * jnp.pi)
  bin_size = 2 * jnp.pi / num_bins
  k = jnp.clip(jnp.floor(angle / bin_size).astype(jnp.int32), 0, num_bins - 1)
  sensor = jnp.maximum(0.0, max_dist - dist) / max_dist
  if mask is not None:
    sensor = jnp.where(mask, sensor, 0.0)
  bins = jnp.arange(num_bins)
  onehot = k[:, None] == bins[None, :]
  readings = jnp.where(onehot, sensor[:, None], 0.0)
  if alias:
    alpha = (angle - k * bin_size) / bin_size
    nxt = jnp.mod(k + 1, num_bins)[:, None] == bins[None, :]
    prv = jnp.mod(k - 1, num_bins)[:, None] == bins[None, :]
    readings = jnp.maximum(readings, jnp.where(nxt, (alpha * sensor)[:, None], 0.0))
    readings = jnp.maximum(readings, jnp.where(prv, ((1 - alpha) * sensor)[:, None], 0.0))
  return jnp.max(readings, axis=0).astype(jnp.float32)
