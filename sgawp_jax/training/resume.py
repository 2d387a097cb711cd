"""Continuing a run directory from one of its checkpoints (`sgawp train --resume`)."""

from __future__ import annotations

import os
import sys
from typing import Any

from sgawp_jax.training import rundir
from sgawp_jax.training.checkpoint import Checkpointer


def resume_run(ckpt: Checkpointer, trainer: Any, out: str, meta: dict[str, Any],
               defaults: dict[str, Any], step: int | None) -> tuple[Any, int]:
  """Restores `out`'s checkpoint and checks it against the requested run: its own stored
  config (config.json may have been edited since) and metrics.csv's reach. Returns the
  restored `TrainState` (placed on the trainer's mesh, if any) and its step; a later
  checkpoint (`--resume-step`) or an unreadable one is set aside, not deleted."""
  try:
    state, step = ckpt.restore(trainer.abstract_state(), step)
  except FileNotFoundError as e:
    raise ValueError(str(e)) from e
  for s in [s for s in ckpt.steps() if s > step and s not in dict(ckpt.skipped)]:
    kept = ckpt.set_aside(s, "replaced")  # --resume-step: the run from `step` rewrites it
    print(f"resuming from step {step}: the later checkpoint {s} is kept as "
          f"{os.path.basename(kept)}", file=sys.stderr)
  for s, why in ckpt.skipped:
    kept = ckpt.set_aside(s)
    print(f"checkpoint at step {s} in {out} is unreadable ({why}); resuming from step "
          f"{step} instead (the unreadable one is kept as {os.path.basename(kept)})",
          file=sys.stderr)
  stored = {k: ckpt.restored_meta.get(k) for k in ("algo", "config", "run", "env")}
  diff = rundir.config_diff(stored, meta, defaults)
  if diff:
    raise ValueError(f"the checkpoint at step {step} in {out} was written by another run "
                     f"config than the one requested: {'; '.join(diff)} (was config.json "
                     "edited?); use another --out for a new run")
  path = os.path.join(out, "metrics.csv")
  seen = {(r["step"], r["seed"]) for r in rundir.read_csv(path)} if os.path.exists(path) else set()
  reach = [max((st for st, sd in seen if sd == seed), default=0) for seed in trainer.seeds]
  if min(reach) < step:
    print(f"metrics.csv in {out} reaches step {min(reach)} only, the checkpoint step "
          f"{step}: the rows in between are lost and the file continues from step {step}",
          file=sys.stderr)
  if trainer.placement:  # restored on one device; the programs expect the mesh
    state = trainer.placement.put(state)
  return state, step
