"""What the host loop writes and shows between chunks: the metrics rows of a log step,
the progress bar's line, and the wall time by phase (`timing.json`)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any

from sgawp_jax.training import rundir


@dataclasses.dataclass
class Timing:
  """Wall seconds by phase (written to timing.json, printed at the end)."""

  compile_s: float = 0.0
  warmup_s: float = 0.0
  chunks_s: float = 0.0
  eval_s: float = 0.0
  checkpoint_s: float = 0.0
  log_s: float = 0.0
  total_s: float = 0.0


def write_timing(out: str, timing: Timing) -> None:
  rundir.atomic_write(os.path.join(out, "timing.json"),
                      json.dumps(dataclasses.asdict(timing), indent=2) + "\n")


def host_rows(trainer: Any, step: int, row: dict[str, Any], ev: dict[str, Any] | None,
               sps: float, wall: float) -> list[dict[str, Any]]:
  """One metrics row per seed: the chunk's scalars `row` (`[S]` each), the evaluation
  `ev` (`[S]` each, or None: NaN), the speed and the wall time."""
  rows = []
  for i, seed in enumerate(trainer.seeds):
    r: dict[str, Any] = {"step": step, "seed": seed}
    for k in ("episode_reward", "episode_cost"):
      r[k] = float(row[k][i])
    for k in ("eval_reward", "eval_cost", "eval_cost_rate"):
      r[k] = float(ev[k][i]) if ev is not None else math.nan
    r.update(train_cost_rate=float(row["train_cost_rate"][i]), env_steps_per_s=sps, wall_s=wall)
    r.update({k: float(ev[k][i]) if ev is not None else math.nan
              for k in trainer.eval_names if k not in r})
    r.update({k: float(v[i]) for k, v in row.items() if k not in r})
    rows.append(r)
  return rows


def _num(x: float, fmt: str) -> str:
  return format(x, fmt) if math.isfinite(x) else "-"


def postfix(sps: float, last_eval: tuple[float, float] | None,
             rows: list[dict[str, Any]]) -> str:
  """`sps`, the last evaluation (ER/ESC) and the last finished training episodes."""
  vals = [(r["episode_reward"], r["episode_cost"]) for r in rows
          if math.isfinite(r["episode_reward"])]
  train = (f"{sum(v[0] for v in vals) / len(vals):.2f}/{sum(v[1] for v in vals) / len(vals):.1f}"
           if vals else "-")
  ev = f"{_num(last_eval[0], '.2f')}/{_num(last_eval[1], '.1f')}" if last_eval else "-"
  return f"{sps:,.0f} steps/s, last eval ER/ESC {ev}, train episodes R/C {train}"


def timing_line(t: Timing) -> str:
  return (f"wall {t.total_s:.1f} s: compile {t.compile_s:.1f}, warm-up {t.warmup_s:.1f}, "
          f"chunks {t.chunks_s:.1f}, eval {t.eval_s:.1f}, checkpoints {t.checkpoint_s:.1f}, "
          f"logging {t.log_s:.1f}")
