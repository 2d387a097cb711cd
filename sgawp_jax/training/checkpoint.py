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

import glob
import logging
import os
import re
import shutil
import sys
import threading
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


class CheckpointWriteError(OSError):
  """A checkpoint could not be written (full disk, read-only folder); the older ones stay.
  orbax's writer threads go on failing noisily until the process ends, so the command
  line ends the process at once after saying so."""


class StructureMismatch(ValueError):
  """A checkpoint whose leaves are not the program's: `paths` names the leaves that are
  missing, unexpected or of another shape."""

  def __init__(self, message: str, paths: list[str]):
    super().__init__(message)
    self.paths = paths


class _Unreadable(Exception):
  """A checkpoint whose files cannot be read (emptied, truncated, missing)."""


def _short(e: BaseException) -> str:
  """The cause of an exception in a few words: the OS error tensorstore reports (`No space
  left on device`), else its first line, at most 200 characters."""
  text = (str(e).strip().splitlines() or [""])[0]
  code = re.search(r"os_error_code='?(\d+)", text)
  if code:
    return os.strerror(int(code.group(1)))
  return f"{type(e).__name__}: {text[:200]}"


class Checkpointer:
  """`save(step, state)` / `restore(abstract_state, step=None)` over an orbax manager."""

  def __init__(self, directory: str, max_to_keep: int, meta: dict[str, Any]):
    self.meta = {**meta, "format_version": FORMAT_VERSION}
    self.directory = os.path.abspath(directory)
    self._options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                                 enable_async_checkpointing=False)
    self.mgr = ocp.CheckpointManager(self.directory, options=self._options)

  def steps(self) -> list[int]:
    return sorted(self.mgr.all_steps())

  def latest_step(self) -> int | None:
    return self.mgr.latest_step()

  def save(self, step: int, state: Any) -> None:
    """Writes `state` at `step`; CheckpointWriteError (an OSError) if it cannot be written,
    RuntimeError if orbax silently did not write it."""
    items = [(p, x) for p, x in leaf_paths(state) if x.size > 0]
    # The leaf paths and shapes go into the JSON too: restore checks them before reading.
    meta = {**self.meta, "leaves": {p: list(x.shape) for p, x in items}}
    # orbax writes from worker threads, which log and print each failure of a write as
    # a traceback: they are quiet while saving (a failure is raised here, in one line).
    absl_log = logging.getLogger("absl")
    hooks = (threading.excepthook, sys.excepthook, sys.unraisablehook)
    level = absl_log.level
    absl_log.setLevel(logging.CRITICAL)
    quiet = lambda *_: None
    threading.excepthook, sys.excepthook, sys.unraisablehook = quiet, quiet, quiet
    try:
      saved = self.mgr.save(step, args=ocp.args.Composite(
          state=ocp.args.StandardSave(_nest(items)), meta=ocp.args.JsonSave(meta)))
      self.mgr.wait_until_finished()
    except Exception as e:  # pylint: disable=broad-except
      # A full disk or a read-only folder: the half-written step is removed (the older
      # checkpoints stay, so the run can resume) and the error is one line.
      for tmp in glob.glob(os.path.join(self.directory, f"{step}.orbax-checkpoint-tmp*")):
        shutil.rmtree(tmp, ignore_errors=True)
      raise CheckpointWriteError(
          None, f"checkpoint at step {step} could not be written ({_short(e)}); the run "
          "can resume from the checkpoints before it", self.directory) from e
    finally:
      absl_log.setLevel(level)
      threading.excepthook, sys.excepthook, sys.unraisablehook = hooks
    if not saved or step not in self.mgr.all_steps():
      raise RuntimeError(f"checkpoint at step {step} was not written to {self.directory} "
                         f"(it holds steps {self.steps()})")

  def restore(self, abstract: Any, step: int | None = None, *, fresh: Any = None,
              fresh_prefix: str = "") -> tuple[Any, int]:
    """Restores checkpoint `step` (default: the newest readable one) into the structure of
    `abstract`.

    With `fresh` (a concrete tree shaped like `abstract`), the leaves whose path starts
    with `fresh_prefix` are taken from it instead, neither read nor compared: e.g. a
    policy evaluated with fresh env states when the env's state layout has changed since
    the checkpoint was written.

    Without `step`, an unreadable checkpoint (files emptied, truncated or missing) is
    skipped for the next older one; each skipped step and why is in `self.skipped`. The
    stored metadata of the step restored is in `self.restored_meta`.

    Raises FileNotFoundError when there is none (or `step` is not there); ValueError when
    `step`, or every checkpoint, is unreadable, and on a format or structure mismatch
    (naming the leaves), which no older checkpoint of the same run could mend.
    """
    steps = self.steps()
    if not steps:
      raise FileNotFoundError(f"no checkpoint in {self.directory}")
    if step is not None and step not in steps:
      raise FileNotFoundError(f"no checkpoint at step {step} in {self.directory} "
                              f"(it has {steps})")
    self.skipped: list[tuple[int, str]] = []
    for s in ([step] if step is not None else steps[::-1]):
      try:
        return self._restore(abstract, s, fresh, fresh_prefix), s
      except _Unreadable as e:
        if step is not None:
          raise ValueError(f"checkpoint at step {s} in {self.directory} is unreadable "
                           f"({e})") from e
        self.skipped.append((s, str(e)))
    raise ValueError(f"no readable checkpoint in {self.directory}: "
                     + "; ".join(f"step {s}: {why}" for s, why in self.skipped))

  def _restore(self, abstract: Any, step: int, fresh: Any = None,
               fresh_prefix: str = "") -> Any:
    # The version is read first: a state of another layout would not restore cleanly.
    try:
      meta = self.mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
      if not isinstance(meta, dict):
        raise TypeError(f"metadata is {type(meta).__name__}, not an object")
    except Exception as e:  # pylint: disable=broad-except
      raise _Unreadable(f"its metadata: {_short(e)}") from e
    if meta.get("format_version") != FORMAT_VERSION:
      raise ValueError(f"checkpoint in {self.directory} has format "
                       f"{meta.get('format_version')}, this version reads {FORMAT_VERSION}; "
                       "start a new run (another --out) or use the sgawp-jax that wrote it")
    items = leaf_paths(abstract)
    swapped = (lambda p: fresh is not None and p.startswith(fresh_prefix))
    want = {p: x for p, x in items if x.size > 0 and not swapped(p)}
    have = {p: v for p, v in meta.get("leaves", {}).items() if not swapped(p)}
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    bad_shape = sorted(p for p in set(want) & set(have)
                       if tuple(have[p]) != tuple(want[p].shape))
    if missing or extra or bad_shape:
      parts = [f"{name}: {', '.join(v[:5])}{' ...' if len(v) > 5 else ''}"
               for name, v in (("missing", missing), ("unexpected", extra),
                               ("other shape", bad_shape)) if v]
      raise StructureMismatch(
          f"checkpoint at step {step} in {self.directory} does not match this program's "
          f"state ({'; '.join(parts)}); it was written by another configuration or version",
          missing + extra + bad_shape)
    try:
      # With swapped leaves the stored tree is read whole (orbax restores a subset of
      # it into no target) and the wanted leaves are picked from it.
      target = _nest(list(want.items())) if fresh is None else None
      got = _unnest(self.mgr.restore(step, args=ocp.args.Composite(
          state=ocp.args.StandardRestore(target)))["state"])
      alt = dict(leaf_paths(fresh)) if fresh is not None else {}
      leaves = [alt[p] if swapped(p) else got[p] if x.size > 0 else jnp.zeros(x.shape, x.dtype)
                for p, x in items]
    except Exception as e:  # pylint: disable=broad-except
      raise _Unreadable(f"its arrays: {_short(e)}") from e
    self.restored_meta = meta
    return jax.tree.unflatten(jax.tree.structure(abstract), leaves)

  def set_aside(self, step: int, why: str = "unreadable") -> str:
    """Renames checkpoint `step` to `<step>.<why>` (kept for a look, no longer a step), so
    that a resumed run can write that step again; returns the new path."""
    src = os.path.join(self.directory, str(step))
    dst = f"{src}.{why}"
    k = 1
    while os.path.exists(dst):
      k += 1
      dst = f"{src}.{why}{k}"
    self.mgr.close()
    os.rename(src, dst)
    self.mgr = ocp.CheckpointManager(self.directory, options=self._options)
    return dst

  def close(self) -> None:
    self.mgr.close()
