"""Many hosts: `jax.distributed.initialize` from flags or the environment, so that one
training program spans the devices of several processes.

    # on each of 2 hosts (or 2 processes on one host), before anything else touches JAX:
    sgawp train --coordinator 10.0.0.1:1234 --num-processes 2 --process-id 0 ...
    JAX_COORDINATOR_ADDRESS=10.0.0.1:1234 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=1 sgawp train ...

After `initialize`, `jax.devices()` lists every process's devices and
`sgawp_jax.training.devices.make_mesh` builds the mesh over all of them; each process runs the
same program on its own devices (multi-controller SPMD) and holds the shards of its
devices. The loop's row scalars and evaluation results are replicated (`Placement.gather`)
so every process can read them.

On CPUs the cross-process collectives need gloo (`jax_cpu_collectives_implementation`),
which `initialize` selects; on GPUs JAX uses NCCL by itself. Cluster managers JAX detects
on its own (SLURM, Open MPI, ...) need no flags: `initialize(auto=True)`.
"""

from __future__ import annotations

import os
from typing import Any

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
"""JAX itself reads the first; the other two are read here (JAX only takes the process
count and id from a detected cluster)."""


def settings(coordinator: str | None = None, num_processes: int | None = None,
             process_id: int | None = None,
             environ: dict[str, str] | None = None) -> dict[str, Any] | None:
  """The `jax.distributed.initialize` arguments from the flags, else the environment;
  None when neither asks for more than one process. ValueError on a partial set."""
  env = os.environ if environ is None else environ
  coordinator = coordinator or env.get("JAX_COORDINATOR_ADDRESS") or None
  if num_processes is None and env.get("JAX_NUM_PROCESSES"):
    num_processes = int(env["JAX_NUM_PROCESSES"])
  if process_id is None and env.get("JAX_PROCESS_ID"):
    process_id = int(env["JAX_PROCESS_ID"])
  given = {"coordinator": coordinator, "num_processes": num_processes,
           "process_id": process_id}
  if all(v is None for v in given.values()):
    return None
  missing = [k for k, v in given.items() if v is None]
  if missing:
    raise ValueError(f"multi-process training needs --coordinator, --num-processes and "
                     f"--process-id (or {', '.join(ENV_VARS)}); missing: {missing}")
  if num_processes < 1 or not 0 <= process_id < num_processes:
    raise ValueError(f"need 0 <= process_id < num_processes, got {process_id} and "
                     f"{num_processes}")
  return {"coordinator_address": coordinator, "num_processes": num_processes,
          "process_id": process_id}


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, *, auto: bool = False,
               timeout_s: int = 300) -> bool:
  """Joins this process to a multi-process JAX program; returns whether it did.

  Must run before the first JAX computation (it fixes the device list). With nothing
  given and `auto=False` it does nothing, so single-process runs are unchanged.
  """
  import jax  # pylint: disable=g-import-not-at-top
  kw = settings(coordinator, num_processes, process_id)
  if kw is None and not auto:
    return False
  if kw is not None and kw["num_processes"] == 1:
    return False
  # On CPU the default collectives are process-local; gloo spans processes. The setting
  # is ignored by the GPU and TPU backends.
  jax.config.update("jax_cpu_collectives_implementation", "gloo")
  jax.distributed.initialize(**(kw or {}), initialization_timeout=timeout_s)
  return True


def train_command(cmd: Any) -> list[dict[str, Any]]:
  """`sgawp train` over several processes (after `initialize`): every process runs the
  same program over all devices; process 0 shows progress and prints the last
  evaluation. No run directory is written: orbax checkpoints of arrays that span
  processes need every process to save into one shared directory, not supported yet."""
  from sgawp_jax.training import devices  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.loop import train  # pylint: disable=g-import-not-at-top
  o = cmd.output
  if o.resume:
    raise ValueError("--resume is not supported over several processes yet")
  rows = train(cmd.run, cmd.algo, cmd.config, progress=o.progress and is_main(),
               devices=len(devices.available(o.devices)))
  last = [r for r in rows if r["step"] == rows[-1]["step"]] if rows else []
  if is_main() and last:
    from sgawp_jax.training.evaluation import final_line  # pylint: disable=g-import-not-at-top
    print(final_line(last, cmd.run.eval_episodes, name=cmd.algo, env=cmd.run.env) +
          " (nothing written: several processes)")
  return rows


def is_main() -> bool:
  """True on process 0 (the one that writes run directories and prints)."""
  import jax  # pylint: disable=g-import-not-at-top
  return jax.process_index() == 0
