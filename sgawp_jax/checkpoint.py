"""Orbax checkpoints of the whole training carry (learners, optimiser states, ICM, buffer,
threshold tracker, env states, RNG, counters) with the resolved config as JSON metadata.

Saves are synchronous: the carry is donated to the next chunk, so its buffers must be
written out before the loop continues.
"""

from __future__ import annotations

import os
from typing import Any

import orbax.checkpoint as ocp

FORMAT_VERSION = 1


class Checkpointer:
  """`save(step, carry)` / `restore_latest(abstract_carry)` over an orbax CheckpointManager."""

  def __init__(self, directory: str, max_to_keep: int, meta: dict[str, Any]):
    self.meta = {**meta, "format_version": FORMAT_VERSION}
    self.mgr = ocp.CheckpointManager(
        os.path.abspath(directory),
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                             enable_async_checkpointing=False))

  def save(self, step: int, carry: Any) -> None:
    self.mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(carry),
                                                meta=ocp.args.JsonSave(self.meta)))
    self.mgr.wait_until_finished()

  def restore_latest(self, abstract: Any) -> tuple[Any, int]:
    """Restores the newest checkpoint into the structure of `abstract` (from `eval_shape`).

    Raises FileNotFoundError when there is none, ValueError on a format mismatch.
    """
    step = self.mgr.latest_step()
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {self.mgr.directory}")
    out = self.mgr.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()))
    if out["meta"].get("format_version") != FORMAT_VERSION:
      raise ValueError(f"checkpoint format {out['meta'].get('format_version')} != {FORMAT_VERSION}")
    return out["state"], step

  def close(self) -> None:
    self.mgr.close()
