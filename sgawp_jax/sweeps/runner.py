"""`sgawp sweep FILE.toml`: runs a sweep's cells, one compiled program per cell.

    runs/<sweep>/manifest.json            every cell: status, wall time, steps, error
    runs/<sweep>/<env>/<label>/           the cell's run directory (`sgawp_jax.training.rundir`)
        final_eval.json                   per-episode deterministic evaluation, [S][M]
    runs/<sweep>/<env>/<label>.status.json  this cell's entry of the manifest (the truth)
    runs/<sweep>/<env>/<label>.lock       held while a process runs the cell

(Status and lock sit beside the run directory, not in it: a fresh start clears the run
directory, and the lock must survive that.)

Re-running skips cells whose status is `done` at the requested `total_steps` (and a cell
whose stored configs differ from what the file now gives it, naming the keys, until
`--rerun-changed` runs it again from scratch; the env's scene, physics and task count
too, as `env.scene` / `env.model` / `env.task`, where the stored run recorded its env's
fingerprint and ran on this backend; fields neither config reads are not compared),
resumes the others from their last checkpoint (a kill loses at most the steps since
it) and starts the rest; a failing cell (bad config, NaN, crash) is recorded with its
error and the sweep goes on. `--retry-failed` runs failed cells again. Machines sharing the
results directory split the grid with `--shard i/n`; the per-cell lock (created with
O_CREAT|O_EXCL) keeps two processes off one cell even if shards overlap. The manifest is
rebuilt from the status files after every cell, so concurrent writers cannot lose an
entry (at worst the manifest lags by one cell until the next rebuild).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import traceback
from typing import Any, Sequence

from sgawp_jax.training import rundir
from sgawp_jax.sweeps import spec as sw
from sgawp_jax.sweeps.estimate import estimate_s
from sgawp_jax.sweeps.lock import LOCK_STALE_S, Watchdog, _side, acquire, release  # noqa: F401
from sgawp_jax.sweeps.stored import (TIME_FORMAT, attempt_wall_s, cell_dir, changed_keys,
                                     env_unrecorded, find_reusable, last_checkpoint,
                                     read_status, skip_reason, write_status)


def run_cell(cell: sw.Cell, d: str, final_episodes: int, *, progress: bool = False,
             reuse_from: str | None = None, stall_s: float = 0.0) -> dict[str, Any]:
  """Trains (or resumes) one cell, then its per-episode final evaluation; returns the
  status written. The caller holds the lock."""
  import jax  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import loop  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import evaluation as policies  # pylint: disable=g-import-not-at-top
  t0 = time.time()
  prev = read_status(d) or {}
  base = dict(cell=cell.key, env=cell.env, label=cell.algo.label, algo=cell.algo.name,
              seeds=cell.run.seeds, total_steps=cell.run.total_steps,
              host=socket.gethostname(), machine=rundir.machine(), started=time.strftime(TIME_FORMAT),
              code=rundir.code_version(), attempt=prev.get("attempt", 0) + 1,
              previous_wall_s=attempt_wall_s(d, prev) + (prev.get("previous_wall_s") or 0.0)
              if prev and prev.get("status") != "done" else 0.0)
  write_status(d, status="running", **base)
  if reuse_from is not None:  # same configs ran elsewhere: copy, do not recompute
    if os.path.exists(d):
      shutil.rmtree(d)
    shutil.copytree(reuse_from, d)
    src = read_status(reuse_from) or {}
    # The numbers are the source's: keep its code, host and times, and name the run that
    # made them (a copy's own source when copied twice) relative to the results root, so
    # that a committed status file holds no path of this machine.
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(d))))
    made = {k: src[k] for k in ("host", "machine", "started", "code") if src.get(k)}
    status = dict(status="done", resumed=False, wall_s=src.get("wall_s"), error=None,
                  previous_wall_s=src.get("previous_wall_s") or 0.0,
                  copied_from=src.get("copied_from")
                  or os.path.relpath(os.path.abspath(reuse_from), root),
                  copied=time.strftime(TIME_FORMAT), timing=src.get("timing"))
    rec = {**base, **made, **status, "finished": src.get("finished") or status["copied"]}
    write_status(d, **rec)
    return rec
  def stalled(idle: float) -> None:
    write_status(d, **base, status="failed", wall_s=time.time() - t0,
                  error=f"stalled: no metrics row for {idle:.0f} s (--stall-timeout)")
    release(d)
  dog = Watchdog(stall_s, stalled) if stall_s > 0 else None
  try:
    last = last_checkpoint(d)
    resumed = last is not None
    if last != cell.run.total_steps:
      # A loss or parameter that turns non-finite stops the run inside `train`
      # (TrainingDiverged) before it is checkpointed: the cell is recorded as failed.
      beat = lambda rows: (os.utime(_side(d, ".lock")), dog and dog.beat())
      loop.train(cell.run, cell.algo.name, cell.config, out=d, resume=resumed,
                 overwrite=not resumed, tensorboard=True, progress=progress, on_log=beat)
    alg, state, meta = policies.load_run(d)
    keys = jax.numpy.stack([jax.random.fold_in(jax.random.PRNGKey(20_011), s)
                            for s in range(cell.run.seed, cell.run.seed + cell.run.seeds)])
    ev = policies.final_eval(alg, state.alg, keys, final_episodes)
    out = {"step": meta["step"], "episodes": final_episodes, "name": meta["name"],
           "seeds": list(range(cell.run.seed, cell.run.seed + cell.run.seeds)),
           **{k: v.tolist() for k, v in ev.items()}}
    rundir.atomic_write(os.path.join(d, "final_eval.json"), json.dumps(out) + "\n")
    status = dict(status="done", resumed=resumed, wall_s=time.time() - t0, error=None)
  except Exception as e:  # pylint: disable=broad-except
    tb = traceback.format_exc().strip().splitlines()
    status = dict(status="failed", wall_s=time.time() - t0,
                  error=f"{type(e).__name__}: {e}", traceback=tb[-12:])
  finally:
    if dog:
      dog.stop()
  timing = os.path.join(d, "timing.json")
  if os.path.exists(timing):
    with open(timing) as f:
      status["timing"] = json.load(f)
  write_status(d, **base, **status, finished=time.strftime(TIME_FORMAT))
  return {**base, **status}


def write_manifest(out: str, sweep: sw.Sweep, all_cells: list[sw.Cell]) -> dict[str, Any]:
  """Rebuilds manifest.json from the cells' status files (atomically)."""
  rows = []
  for c in all_cells:
    st = read_status(cell_dir(out, c)) or {"status": "pending"}
    rows.append({"cell": c.key, "env": c.env, "label": c.algo.label, "algo": c.algo.name,
                 "index": c.index, "seeds": c.run.seeds, "total_steps": c.run.total_steps,
                 **{k: st.get(k) for k in ("status", "attempt", "wall_s", "previous_wall_s",
                                           "error", "host", "machine", "finished",
                                           "code")}})
  man = {"sweep": sweep.name, "file": sweep.path, "description": sweep.description,
         "cost_limit": sweep.cost_limit, "cells": rows}
  if sweep.published:
    man["published"] = sweep.published
  os.makedirs(out, exist_ok=True)
  rundir.atomic_write(os.path.join(out, "manifest.json"), json.dumps(man, indent=2) + "\n")
  return man


SMALL_FILES = ("config.json", "metrics.csv", "final_eval.json", "timing.json")


def export(out: str, dest: str, cells: list[sw.Cell]) -> int:
  """Copies the small files of `cells` (no checkpoints, no event files) and the manifest
  from results `out` to `dest`, e.g. for committing first results; returns the count."""
  n = 0
  for c in cells:
    d, t = cell_dir(out, c), cell_dir(dest, c)
    if not os.path.exists(_side(d, ".status.json")):
      continue
    os.makedirs(t, exist_ok=True)
    shutil.copy2(_side(d, ".status.json"), _side(t, ".status.json"))
    for name in SMALL_FILES:
      if os.path.exists(os.path.join(d, name)):
        shutil.copy2(os.path.join(d, name), os.path.join(t, name))
    n += 1
  shutil.copy2(os.path.join(out, "manifest.json"), os.path.join(dest, "manifest.json"))
  return n


def _fmt_s(s: float) -> str:
  return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.1f} min"


def dry_run(sweep: sw.Sweep, todo: list[sw.Cell], out: str) -> None:
  total, unrecorded = 0.0, 0
  print(f"sweep {sweep.name} ({sweep.path}) -> {out}: {len(todo)} cell(s)")
  print(f"{'#':>3s}  {'cell':42s} {'seeds':>5s} {'steps/seed':>11s} {'estimate':>9s}  status")
  for c in todo:
    d = cell_dir(out, c)
    status = "changed" if changed_keys(c, d) else (read_status(d) or {}).get("status", "pending")
    done = status == "done"
    if done and env_unrecorded(c, d):
      unrecorded += 1
      status = "done, env unrecorded"
    est = estimate_s(c)
    total += 0.0 if done else est
    print(f"{c.index:3d}  {c.key:42s} {c.run.seeds:5d} {c.run.total_steps:11,d} "
          f"{_fmt_s(est):>9s}  {status}")
  print(f"estimated wall time of what is left, one job: {_fmt_s(total)} (2-core CPU rates, "
        "sgawp_jax.sweeps.estimate.RATES)")
  if unrecorded:
    print(f"{unrecorded} done cell(s) record no env fingerprint (written before runs recorded "
          "one): their scene and task are not compared with today's env; the status file's "
          "`code` names the commit that ran each")


def parse(argv: Sequence[str]) -> argparse.Namespace:
  p = argparse.ArgumentParser(prog="sgawp sweep", description=(
      "Run a grid of envs x algorithms x seeds from a TOML file (see sgawp_jax/sweeps/spec.py). "
      "Finished cells are skipped, interrupted ones resumed."))
  p.add_argument("file")
  p.add_argument("--budget", help="the file's [budget.<name>] (default: its [sweep] budget)")
  p.add_argument("--total-steps", type=int, help="env steps per seed (overrides the budget)")
  p.add_argument("--seeds", type=int, help="seeds per cell (overrides the file)")
  p.add_argument("--envs", help="comma-separated subset of the file's envs")
  p.add_argument("--algos", help="comma-separated subset of the file's algo labels")
  p.add_argument("--out", help="results directory (default runs/<sweep name>)")
  p.add_argument("--shard", help="i/n: run the cells with index %% n == i")
  p.add_argument("--jobs", type=int, default=1, help="cells run side by side (subprocesses)")
  p.add_argument("--retry-failed", action="store_true")
  p.add_argument("--rerun-changed", action="store_true", help=(
      "run again, from scratch, the cells whose stored configs differ from what the file "
      "now gives them, or whose env's physics or task changed since they ran (default: "
      "skip them with the differing keys named)"))
  p.add_argument("--no-reuse", action="store_true", help=(
      "run a cell even if a sibling sweep under the same root finished identical configs "
      "(default: copy that run)"))
  p.add_argument("--dry-run", action="store_true", help="print cells, budgets, estimate")
  p.add_argument("--stall-timeout", type=float, default=1200.0, help=(
      "seconds without a metrics row (compile included) after which the cell is recorded "
      "as failed and the process exits (0: never)"))
  p.add_argument("--progress", action="store_true", help="progress bar per cell")
  p.add_argument("--export", metavar="DIR", help=(
      "run nothing: copy the selected cells' small files (config, metrics, final eval, "
      "status; no checkpoints) and the manifest from --out to DIR"))
  p.add_argument("--only", help=argparse.SUPPRESS)  # one cell key (the --jobs workers)
  return p.parse_args(list(argv))


def main(argv: Sequence[str]) -> None:
  a = parse(argv)
  sweep = sw.load(a.file)
  split = lambda s: [x.strip() for x in s.split(",") if x.strip()] if s else None
  grid = sw.cells(sweep, budget=a.budget, total_steps=a.total_steps, seeds=a.seeds)
  todo = sw.shard(sw.cells(sweep, budget=a.budget, total_steps=a.total_steps, seeds=a.seeds,
                           envs=split(a.envs), algos=split(a.algos)), a.shard)
  if a.only:
    todo = [c for c in todo if c.key == a.only]
  out = a.out or os.path.join("runs", sweep.name)
  if a.dry_run:
    dry_run(sweep, todo, out)
    return
  if a.export:
    write_manifest(out, sweep, grid)
    print(f"exported {export(out, a.export, todo)} cell(s) from {out} to {a.export}")
    return
  if a.jobs < 1:
    raise ValueError(f"--jobs must be >= 1, got {a.jobs}")
  write_manifest(out, sweep, grid)
  if a.jobs > 1:
    _run_jobs(a, argv, todo, out)
  else:
    for c in todo:
      d = cell_dir(out, c)
      why = skip_reason(c, d, a.retry_failed, a.rerun_changed)
      if why:
        print(f"[{sweep.name}] {c.key}: skipped, {why}", flush=True)
        continue
      if not acquire(d):
        print(f"[{sweep.name}] {c.key}: skipped, another process holds {d}/.lock", flush=True)
        continue
      try:
        print(f"[{sweep.name}] {c.key}: {c.run.seeds} seed(s) x {c.run.total_steps:,} steps",
              flush=True)
        if changed_keys(c, d):  # its checkpoints are another config's: never resume them
          shutil.rmtree(d)
        src = None if a.no_reuse else find_reusable(c, out)
        st = run_cell(c, d, sweep.final_eval_episodes, progress=a.progress, reuse_from=src,
                      stall_s=a.stall_timeout)
      finally:
        release(d)
      print(f"[{sweep.name}] {c.key}: {st['status']} in {_fmt_s(st['wall_s'])}"
            + (f" (copied from {st['copied_from']})" if st.get("copied_from") else "")
            + (f": {st['error']}" if st.get("error") else ""), flush=True)
      write_manifest(out, sweep, grid)
  man = write_manifest(out, sweep, grid)
  counts: dict[str, int] = {}
  for r in man["cells"]:
    counts[r["status"]] = counts.get(r["status"], 0) + 1
  print(f"[{sweep.name}] manifest {os.path.join(out, 'manifest.json')}: "
        + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())), flush=True)
  mine = {c.key for c in todo}
  failed = [r["cell"] for r in man["cells"] if r["cell"] in mine and r["status"] == "failed"]
  if failed:
    print(f"[{sweep.name}] {len(failed)} cell(s) failed: {', '.join(failed[:5])}"
          f"{' ...' if len(failed) > 5 else ''} (errors in manifest.json; --retry-failed "
          "runs them again)", file=sys.stderr, flush=True)
    raise SystemExit(1)


def _run_jobs(a: argparse.Namespace, argv: Sequence[str], todo: list[sw.Cell], out: str) -> None:
  """Up to `a.jobs` cells at once, each in its own process (its own compile and lock)."""
  argv = list(argv)
  base = [x for i, x in enumerate(argv)  # argv without `--jobs J` / `--jobs=J`
          if not x.startswith("--jobs") and not (i and argv[i - 1] == "--jobs")]
  logs = os.path.join(out, "logs")
  os.makedirs(logs, exist_ok=True)
  running: list[tuple[subprocess.Popen, Any, sw.Cell, int]] = []
  queue = [c for c in todo if not skip_reason(c, cell_dir(out, c), a.retry_failed, a.rerun_changed)]
  while queue or running:
    while queue and len(running) < a.jobs:
      c = queue.pop(0)
      log = open(os.path.join(logs, c.key.replace("/", "__") + ".log"), "a")
      cmd = [sys.executable, "-m", "sgawp_jax.cli.main", "sweep", *base, "--only", c.key,
             "--out", out]
      before = (read_status(cell_dir(out, c)) or {}).get("attempt", 0)
      running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log, c,
                      before))
      print(f"started {c.key} (pid {running[-1][0].pid})", flush=True)
    time.sleep(1.0)
    for job in list(running):
      p, log, c, before = job
      if p.poll() is not None:
        log.close()
        running.remove(job)
        _record_dead_worker(c, cell_dir(out, c), p.returncode, before, log.name)


def _record_dead_worker(c: sw.Cell, d: str, code: int, before: int, log: str) -> None:
  """A worker that exited without recording its cell's outcome (killed, out of memory,
  crashed before the cell started) leaves a stale status; record the cell as failed,
  with the end of its log, so that the manifest and the exit code say so."""
  st = read_status(d) or {}
  if code == 0 or (st.get("attempt", 0) > before and st.get("status") != "running"):
    return  # the worker recorded the outcome (a failed cell exits 1 after recording it)
  try:
    with open(log, errors="replace") as f:
      tail = f.read().strip().splitlines()[-12:]
  except OSError:
    tail = []
  rec = {**st, "cell": c.key, "env": c.env, "label": c.algo.label, "algo": c.algo.name,
         "seeds": c.run.seeds, "total_steps": c.run.total_steps,
         "attempt": max(st.get("attempt", 0), before + 1), "status": "failed",
         "error": f"worker process exited with code {code} before recording the cell's "
                  f"outcome (log: {log})",
         "traceback": tail, "finished": time.strftime(TIME_FORMAT)}
  write_status(d, **rec)
  print(f"{c.key}: worker exited with code {code} without recording it; marked failed "
        f"(log: {log})", file=sys.stderr, flush=True)
