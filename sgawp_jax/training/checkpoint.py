"""Orbax checkpoints of the whole training state (learners, optimiser states, buffer, env
states, RNG, counters) with the run's config as JSON metadata.

Leaves are stored under their tree paths (`alg/agent/buffer/data/obs`, ...), so a
checkpoint written by a program whose state has another structure fails with an error
naming the leaves that differ, instead of restoring values into the wrong places.
Orbax refuses zero-size arrays (MJX `Data` has some, e.g. `act` for a robot without
actuator state); those are left out and refilled with zeros of their shape.

Saves are synchronous: the state is donated to the next chunk, so its buffers must be
written out before the loop continues; every save is checked to have happened.
"""

from __future__ import annotations

import os
import re
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

FORMAT_VERSION = 4
"""Bumped whenever the stored layout changes (4: leaves keyed by tree path, generic loop)."""


def _key_name(k: Any) -> str:
  for attr in ("name", "key", "idx"):
    if hasattr(k, attr):
      return str(getattr(k, attr))
  return str(k)


def leaf_paths(tree: Any) -> list[tuple[str, Any]]:
  """`(path, leaf)` for every leaf, path like `alg/agent/buffer/size`."""
  flat, _ = jax.tree_util.tree_flatten_with_path(tree)
  out = []
  for path, leaf in flat:
    name = "/".join(re.sub(r"[^A-Za-z0-9_-]", "_", _key_name(k)) for k in path)
    out.append((name, leaf))
  return out


def _nest(items: list[tuple[str, Any]]) -> dict[str, Any]:
  root: dict[str, Any] = {}
  for path, leaf in items:
    node = root
    parts = path.split("/")
    for p in parts[:-1]:
      node = node.setdefault(p, {})
    node[parts[-1]] = leaf
  return root


def _unnest(tree: Any, prefix: str = "") -> dict[str, Any]:
  if not isinstance(tree, dict):
    return {prefix: tree}
  out = {}
  for k, v in tree.items():
    out.update(_unnest(v, f"{prefix}/{k}" if prefix else str(k)))
  return out


class Checkpointer:
  """`save(step, state)` / `restore(abstract_state, step=None)` over an orbax manager."""

  def __init__(self, directory: str, max_to_keep: int, meta: dict[str, Any]):
    self.meta = {**meta, "format_version": FORMAT_VERSION}
    self.directory = os.path.abspath(directory)
    self.mgr = ocp.CheckpointManager(
        self.directory,
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                             enable_async_checkpointing=False))

  def steps(self) -> list[int]:
    return sorted(self.mgr.all_steps())

  def latest_step(self) -> int | None:
    return self.mgr.latest_step()

  def save(self, step: int, state: Any) -> None:
    """Writes `state` at `step`; RuntimeError if orbax did not write it."""
    items = [(p, x) for p, x in leaf_paths(state) if x.size > 0]
    # The leaf paths and shapes go into the JSON too: restore checks them before reading.
    meta = {**self.meta, "leaves": {p: list(x.shape) for p, x in items}}
    saved = self.mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_nest(items)),
                                                        meta=ocp.args.JsonSave(meta)))
    self.mgr.wait_until_finished()
    if not saved or step not in self.mgr.all_steps():
      raise RuntimeError(f"checkpoint at step {step} was not written to {self.directory} "
                         f"(it holds steps {self.steps()})")

  def restore(self, abstract: Any, step: int | None = None) -> tuple[Any, int]:
    """Restores checkpoint `step` (default the newest) into the structure of `abstract`.

    Raises FileNotFoundError when there is none, ValueError on a format or structure
    mismatch (naming the leaves).
    """
    step = self.mgr.latest_step() if step is None else step
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {self.directory}")
    if step not in self.mgr.all_steps():
      raise FileNotFoundError(f"no checkpoint at step {step} in {self.directory} "
                              f"(it has {self.steps()})")
    # The version is read first: a state of another layout would not restore cleanly.
    meta = self.mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    if meta.get("format_version") != FORMAT_VERSION:
      raise ValueError(f"checkpoint in {self.directory} has format "
                       f"{meta.get('format_version')}, this version reads {FORMAT_VERSION}; "
                       "start a new run (another --out) or use the sgawp-jax that wrote it")
    items = leaf_paths(abstract)
    want = {p: x for p, x in items if x.size > 0}
    have = meta.get("leaves", {})
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    bad_shape = sorted(p for p in set(want) & set(have)
                       if tuple(have[p]) != tuple(want[p].shape))
    if missing or extra or bad_shape:
      parts = [f"{name}: {', '.join(v[:5])}{' ...' if len(v) > 5 else ''}"
               for name, v in (("missing", missing), ("unexpected", extra),
                               ("other shape", bad_shape)) if v]
      raise ValueError(f"checkpoint at step {step} in {self.directory} does not match this "
                       f"program's state ({'; '.join(parts)}); it was written by another "
                       "configuration or version")
    got = _unnest(self.mgr.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(_nest(list(want.items())))))["state"])
    leaves = [got[p] if x.size > 0 else jnp.zeros(x.shape, x.dtype) for p, x in items]
    treedef = jax.tree.structure(abstract)
    return jax.tree.unflatten(treedef, leaves), step

  def close(self) -> None:
    self.mgr.close()
