"""Orbax checkpoints of the whole training carry (learners, optimiser states, ICM, buffer,
threshold tracker, env states, RNG, counters) with the resolved config as JSON metadata.

Saves are synchronous: the carry is donated to the next chunk, so its buffers must be
written out before the loop continues. Orbax refuses zero-size arrays (MJX `Data` has
some, e.g. `act` for a robot without actuator state), so the carry is stored as a dict of
its non-empty leaves keyed by leaf index; restore rebuilds the tree from the abstract
carry and fills the empty leaves with zeros of their shape.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

FORMAT_VERSION = 3
"""Bumped whenever the carry's leaves change (3: the ICM's running error mean)."""


def _nonempty(leaves: list[Any]) -> dict[str, Any]:
  return {str(i): x for i, x in enumerate(leaves) if x.size > 0}


class Checkpointer:
  """`save(step, carry)` / `restore_latest(abstract_carry)` over an orbax CheckpointManager."""

  def __init__(self, directory: str, max_to_keep: int, meta: dict[str, Any]):
    self.meta = {**meta, "format_version": FORMAT_VERSION}
    self.mgr = ocp.CheckpointManager(
        os.path.abspath(directory),
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                             enable_async_checkpointing=False))

  def save(self, step: int, carry: Any) -> None:
    payload = _nonempty(jax.tree.leaves(carry))
    self.mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(payload),
                                                meta=ocp.args.JsonSave(self.meta)))
    self.mgr.wait_until_finished()

  def restore_latest(self, abstract: Any) -> tuple[Any, int]:
    """Restores the newest checkpoint into the structure of `abstract` (from `eval_shape`).

    Raises FileNotFoundError when there is none, ValueError on a format mismatch.
    """
    step = self.mgr.latest_step()
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {self.mgr.directory}")
    # The version is read first: a carry of another layout would not restore cleanly.
    meta = self.mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    if meta.get("format_version") != FORMAT_VERSION:
      raise ValueError(f"checkpoint in {self.mgr.directory} has format "
                       f"{meta.get('format_version')}, this version reads {FORMAT_VERSION}; "
                       "start a new run (another --out) or use the sgawp-jax that wrote it")
    leaves, treedef = jax.tree.flatten(abstract)
    got = self.mgr.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(_nonempty(leaves))))["state"]
    full = [got[str(i)] if x.size > 0 else jnp.zeros(x.shape, x.dtype)
            for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, full), step

  def close(self) -> None:
    self.mgr.close()
