"""Device placement (sgawp_jax.training.devices) and multi-process setup (sgawp_jax.training.distributed).

The multi-device checks run tiny PPO programs on the fake env in child processes: one
with 2 forced host CPU devices (XLA_FLAGS must be set before JAX is imported), and two
processes joined by `jax.distributed` on localhost (one CPU device each). Each compares
against the unsharded program: same rows and parameters up to float noise.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from sgawp_jax.training import devices
from sgawp_jax.training import distributed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHUNKS, ITERS = 2, 2  # rows compared, iterations per row


def _program(seeds: int, n_devices: int | None) -> dict:
  """Runs `CHUNKS` chunks of a tiny PPO; its rows, placement and final parameters."""
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import registry as algos  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import loop  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.config import RunConfig  # pylint: disable=g-import-not-at-top
  from envs.fake import PointMassEnv  # pylint: disable=g-import-not-at-top
  spec = algos.get("ppo")
  cfg = dataclasses.replace(spec.default(), num_envs=8, unroll_length=5, hidden=(16, 16),
                            stagger_groups=1, value_epochs=1, value_minibatches=2)
  alg = spec.build(PointMassEnv(20), cfg, episode_length=20, eval_episodes=2)
  run = RunConfig(env="fake:PointMass", seeds=seeds, episode_length=20, log_every=40,
                  eval_every=40, checkpoint_every=40, total_steps=400)
  tr = loop.Trainer(alg, run, devices=n_devices)
  state = tr.init()
  rows = []
  for _ in range(CHUNKS):
    state, row = tr.chunk(state, jnp.int32(ITERS))
    rows.append({k: np.asarray(v).tolist() for k, v in jax.device_get(row).items()})
  out = {"rows": rows, "mode": tr.placement.mode if tr.placement else None}
  obs = state.alg.env.obs
  out["obs_devices"] = len(obs.sharding.device_set)
  out["obs_spec"] = str(getattr(obs.sharding, "spec", None))
  if obs.is_fully_addressable:
    out["params"] = [np.asarray(x).ravel().tolist()
                     for x in jax.tree.leaves(state.alg.agent.policy)]
  if tr.placement and state.alg.env.obs.is_fully_addressable:
    # What `train` does with a restored checkpoint: a host copy placed again continues
    # exactly as the state it came from (same compiled chunk, no recompile).
    again = tr.placement.put(jax.device_get(state))
    _, want = tr.chunk(state, jnp.int32(1))
    _, got = tr.chunk(again, jnp.int32(1))
    out["put_again_equal"] = all(np.array_equal(want[k], got[k], equal_nan=True) for k in want)
  return out


def _child(mode: str, *args: str) -> None:
  if mode == "forced":
    # One unsharded reference: run i depends only on seed i, so seed 0 of the 2-seed
    # program is the 1-seed program (one compile fewer).
    res = {"ref": _program(2, None), "two": _program(2, 2), "one_seed_two": _program(1, 2)}
  else:  # "process": args = port, process id
    distributed.initialize(f"localhost:{args[0]}", 2, int(args[1]), timeout_s=120)
    res = {"two": _program(2, 2), "count": jax.device_count(),
           "local": jax.local_device_count()}
  print("RESULT " + json.dumps(res), flush=True)


def _start(*args: str, xla_flags: str = "", tag: str) -> subprocess.Popen:
  flags = " ".join(f for f in (os.environ.get("XLA_FLAGS", ""), xla_flags) if f)
  env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu",
             PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
  # The children run at once and two of them compile the same programs: a cache directory
  # each, as two writers of one entry can abort a process (see tests/conftest.py).
  cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
  if cache:
    env["JAX_COMPILATION_CACHE_DIR"] = env["SGAWP_COMPILE_CACHE"] = f"{cache}-{tag}"
  return subprocess.Popen([sys.executable, os.path.abspath(__file__), *args], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def _result(p: subprocess.Popen, timeout: float = 240) -> dict:
  out, err = p.communicate(timeout=timeout)
  lines = [l for l in out.splitlines() if l.startswith("RESULT ")]
  assert p.returncode == 0 and lines, f"child failed ({p.returncode}):\n{err[-3000:]}"
  return json.loads(lines[-1][7:])


def _close_rows(a: list[dict], b: list[dict]) -> None:
  assert a[0].keys() == b[0].keys()
  for ra, rb in zip(a, b):
    for k in ra:
      np.testing.assert_allclose(rb[k], ra[k], rtol=1e-4, atol=1e-6, err_msg=k)


@pytest.fixture(scope="module")
def children():
  """The forced-2-device child and the two `jax.distributed` children, run together."""
  with socket.socket() as s:
    s.bind(("localhost", 0))
    port = str(s.getsockname()[1])
  forced = _start("forced", xla_flags="--xla_force_host_platform_device_count=2", tag="forced")
  procs = [_start("process", port, str(i), tag=f"process{i}") for i in range(2)]
  res = {"forced": _result(forced)}
  res["procs"] = [_result(p) for p in procs]
  return res


def test_two_devices_match_one(children):
  """Seeds split (2 seeds) and envs split (1 seed, 8 envs): the sharded program is the
  unsharded one up to float noise, and the state really lives on both devices."""
  P = jax.sharding.PartitionSpec
  r = children["forced"]
  ref = r["ref"]
  assert ref["mode"] is None and any(_finite(row["episode_reward"]) for row in ref["rows"])
  first = {"rows": [{k: v[:1] for k, v in row.items()} for row in ref["rows"]],
           "params": [p[:len(p) // 2] for p in ref["params"]]}  # seed 0's half of [2, ...]
  for got, want, mode, spec in ((r["two"], ref, "seed", P("batch")),
                                (r["one_seed_two"], first, "env", P(None, "batch"))):
    assert got["mode"] == mode and got["put_again_equal"]
    assert got["obs_devices"] == 2 and got["obs_spec"] == str(spec)
    _close_rows(want["rows"], got["rows"])
    for x, y in zip(want["params"], got["params"]):
      np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-6)


def _finite(v) -> bool:
  return bool(np.isfinite(np.asarray(v, float)).any())


def test_two_processes_match_one(children):
  """`jax.distributed` over two localhost processes (gloo): one device each, the seed
  axis split across them; every process reads the same rows as one process alone."""
  ref = children["forced"]["ref"]["rows"]
  for r in children["procs"]:
    assert r["count"] == 2 and r["local"] == 1 and r["two"]["mode"] == "seed"
    assert r["two"]["obs_devices"] == 2
    _close_rows(ref, r["two"]["rows"])


# ---- in-process: rules and argument handling (one device) -----------------------------------

def test_choose_mode():
  assert devices.choose_mode(8, 16, 8) == "seed"
  assert devices.choose_mode(1, 16, 8) == "env"
  assert devices.choose_mode(3, 16, 2) == "env"
  with pytest.raises(ValueError, match="divide neither"):
    devices.choose_mode(3, 5, 2)


def test_too_many_devices():
  with pytest.raises(ValueError, match="xla_force_host_platform_device_count"):
    devices.available(jax.device_count() + 1)
  with pytest.raises(ValueError):
    devices.make_mesh(0)


def test_specs_follow_the_seed_or_env_axis():
  """Seed mode splits every [S, ...] leaf but the scalar counter; env mode only the env
  state's axis 1; `env_batch` reads N from the env leaves."""
  from flax import struct  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.loop import TrainState  # pylint: disable=g-import-not-at-top

  @struct.dataclass
  class Carry:
    params: jax.Array
    env: dict

  sds = jax.ShapeDtypeStruct
  st = TrainState(alg=Carry(params=sds((4, 3), np.float32),
                            env={"obs": sds((4, 6, 2), np.float32), "t": sds((4, 6), np.int32)}),
                  iteration=sds((), np.int32), train_cost=sds((4,), np.float32))
  assert devices.env_batch(st.alg) == 6
  mesh = devices.make_mesh(1)
  P = jax.sharding.PartitionSpec
  seed = devices.Placement(mesh, "seed", 4).shardings(st)
  assert seed.alg.params.spec == P("batch") and seed.alg.env["obs"].spec == P("batch")
  assert seed.iteration.spec == P() and seed.train_cost.spec == P("batch")
  env = devices.Placement(mesh, "env", 4).shardings(st)
  assert env.alg.params.spec == P() and env.train_cost.spec == P()
  assert env.alg.env["obs"].spec == P(None, "batch") and env.alg.env["t"].spec == P(None, "batch")


def test_distributed_settings():
  assert distributed.settings(environ={}) is None
  assert distributed.settings("h:1", 2, 1, environ={}) == {
      "coordinator_address": "h:1", "num_processes": 2, "process_id": 1}
  env = {"JAX_COORDINATOR_ADDRESS": "h:2", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
  assert distributed.settings(environ=env)["process_id"] == 3
  assert distributed.settings(process_id=0, environ=env)["process_id"] == 0  # flag wins
  with pytest.raises(ValueError, match="missing"):
    distributed.settings("h:1", environ={})
  with pytest.raises(ValueError, match="process_id < num_processes"):
    distributed.settings("h:1", 2, 2, environ={})
  assert not distributed.initialize()  # nothing asked for: single process, untouched


if __name__ == "__main__":
  _child(*sys.argv[1:])
