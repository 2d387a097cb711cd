"""Everything "massively vectorised" claims, measured on the first accelerator it meets.

    python experiments/gpu_bench.py [--out results.json] [--quick] [--budget-s 480]
    (default --out runs/gpu_bench.json)

Measures, in this order (the most wanted figures first, so a cut-off run still has them):

1. the device (`device_kind`, platform, count);
2. env-steps/s and compile time of the MJX env step (`wrap_for_training`, uniform random
   actions, a jitted `lax.scan` of `--scan` steps) for PointGoal2 at 1k, 4k, 16k, 64k envs;
3. end-to-end training env-steps/s of PPO and SGAWP on PointGoal2 with 1 and 8 seeds
   (`loop.Trainer`: compiled once; the policies are trained through the algorithm's
   warm-up plus learning iterations (SGAWP 50, PPO 2) before one timed chunk);
4. CarGoal2 and DoggoGoal2 as in 2;
5. PointGoal2 at 16k with the full scene for every env (no active-set step) and with 8
   solver iterations, to see whether the active set still pays on an accelerator;
with several devices, after 2: PointGoal2 at the two largest sizes split over all of
them (`sgawp_jax.training.devices.ShardedStep`), against one device.

Robustness: each group runs in its own worker process under a time budget (a compile that
hangs or an OOM cannot take the whole run down), sizes run small to large and a group
stops after an error (OOM is recorded as such) or when the next size would not fit its
budget; rows print as they come and the JSON is rewritten after every row, so a timeout
keeps what was measured. Peak device memory comes from `device.memory_stats()`
(`peak_bytes_in_use`, per worker: the group's peak) where the backend has it.

On a CPU the sizes shrink (`--quick`: PointGoal2 and the two trainings, small sizes, a few
minutes); `--tiny` is the test suite's variant (fake env allowed via `--envs`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
K = 1024


# ---- worker side (runs in a child process) --------------------------------------------------

def _emit(rec: dict[str, Any]) -> None:
  print("RESULT " + json.dumps(rec), flush=True)


def _peak() -> int | None:
  import jax  # pylint: disable=g-import-not-at-top
  try:  # None on backends without allocator stats (CPU)
    stats = jax.local_devices()[0].memory_stats() or {}
  except Exception:  # pylint: disable=broad-except
    return None  # e.g. after an OOM left the device unusable
  return stats.get("peak_bytes_in_use")


def _error(e: BaseException) -> str:
  msg = f"{type(e).__name__}: {e}"
  oom = any(s in msg for s in ("RESOURCE_EXHAUSTED", "Out of memory", "out of memory", "OOM"))
  return ("OOM: " if oom else "") + msg[:400]


def _make_env(name: str, **overrides: Any) -> Any:
  if name.startswith("fake:"):
    from sgawp_jax.training.loop import make_env  # pylint: disable=g-import-not-at-top
    return make_env(name)
  import envs  # pylint: disable=g-import-not-at-top
  return envs.make(name, backend="mjx", **overrides)  # the accelerator backend, on purpose


class _FullScene:
  """An env whose batched step is `vmap(step_single)`: the full scene for every env."""

  def __init__(self, env: Any):
    self._env = env
    self.step = env.step_single

  def __getattr__(self, name: str) -> Any:
    if name == "step_batch":
      raise AttributeError(name)
    return getattr(self._env, name)


def env_group(g: dict[str, Any]) -> None:
  """One env at ascending sizes: `{env, sizes, scan, budget_s, variant, overrides}`."""
  import jax  # pylint: disable=g-import-not-at-top
  import envs.wrappers as W  # pylint: disable=g-import-not-at-top
  t_start, last = time.time(), None
  for n in g["sizes"]:
    rec = {"kind": "env", "env": g["env"], "num_envs": n, "variant": g["variant"]}
    if last is not None:  # the next size: compile about as long, run ~n/last_n as long
      est = last["compile_s"] + last["wall_s"] * n / last["num_envs"] * 2
      if time.time() - t_start + est > g["budget_s"]:
        _emit({**rec, "skipped": f"budget ({est:.0f} s estimated)"})
        return
    try:
      raw = _make_env(g["env"], **g["overrides"])
      env = W.wrap_for_training(_FullScene(raw) if g["variant"] == "full_scene" else raw)
      steps, place = g["scan"], (lambda x: x)
      if g["variant"] == "all_devices":  # the batch split over every device, shard_map step
        from sgawp_jax.training import devices  # pylint: disable=g-import-not-at-top
        pl = devices.Placement(devices.make_mesh(), "seed", jax.device_count())
        env = pl.wrap_env(env)
        spec = jax.sharding.NamedSharding(pl.mesh, jax.sharding.PartitionSpec(devices.AXIS))
        place = lambda tree: jax.lax.with_sharding_constraint(
            tree, jax.tree.map(lambda _: spec, tree))
        rec["devices"] = pl.size

      def run(state, key):
        def body(s, k):
          a = place(jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0))
          s = env.step(s, a)
          return place(s), s.reward.mean()
        return jax.lax.scan(body, place(state), jax.random.split(key, steps))

      t = time.time()
      state = jax.jit(lambda k: place(env.reset(k)))(jax.random.split(jax.random.PRNGKey(0), n))
      exe = jax.jit(run, donate_argnums=0).lower(state, jax.random.PRNGKey(1)).compile()
      compile_s = time.time() - t
      state, _ = exe(state, jax.random.PRNGKey(1))  # first run: warm caches, episode mix
      jax.block_until_ready(state)
      calls, t = 0, time.time()
      while calls < 2 or (time.time() - t < g["min_time_s"] and calls < 50):
        state, r = exe(state, jax.random.PRNGKey(2 + calls))
        jax.block_until_ready(r)
        calls += 1
      wall = time.time() - t
      last = {**rec, "compile_s": round(compile_s, 2), "wall_s": round(wall, 3),
              "env_steps": calls * steps * n, "steps_per_s": calls * steps * n / wall,
              "peak_bytes": _peak(), "mean_reward": float(r.mean())}
      _emit(last)
    except Exception as e:  # pylint: disable=broad-except
      _emit({**rec, "error": _error(e), "peak_bytes": _peak()})
      return  # a larger batch would fail too (or the device is in a bad state)


def train_group(g: dict[str, Any]) -> None:
  """One algorithm at ascending seed counts: `{algo, env, seeds, config, warm_iters,
  min_time_s, budget_s}`."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import registry as algos  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.config import RunConfig  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training.loop import Trainer  # pylint: disable=g-import-not-at-top
  t_start, last = time.time(), None
  for s in g["seeds"]:
    rec = {"kind": "train", "algo": g["algo"], "env": g["env"], "seeds": s,
           "config": g["config"]}
    if last is not None:
      est = last["compile_s"] + (last["warm_s"] + last["wall_s"]) * 2
      if time.time() - t_start + est > g["budget_s"]:
        _emit({**rec, "skipped": f"budget ({est:.0f} s estimated)"})
        return
    try:
      spec = algos.get(g["algo"])
      cfg = _replace(spec.default(), g["config"])
      raw = _make_env(g["env"])
      # An explicit length (before commit e86e768 the on-policy classes refused None).
      alg = spec.build(raw, cfg, episode_length=g.get("episode_length") or raw.episode_length,
                       eval_episodes=1)
      spi = alg.steps_per_iter
      run = RunConfig(env=g["env"], seeds=s, log_every=spi, eval_every=spi,
                      checkpoint_every=spi, total_steps=spi * 10**6,  # only validated here
                      episode_length=g.get("episode_length"))
      tr = Trainer(alg, run)
      init, c1 = tr.compiled("init")  # each program compiled ahead of time, timed apart
      state = init()
      warm, c2 = tr.compiled("warmup", state)
      state = warm(state)
      chunk, c3 = tr.compiled("chunk", state, jnp.int32(1))
      t = time.time()
      state, row = chunk(state, jnp.int32(g["warm_iters"]))  # learning before timing
      jax.block_until_ready(row)
      warm_s = time.time() - t
      per = max(1, int(g["warm_iters"] * g["min_time_s"] / max(warm_s, 1e-3)))
      per = min(per, g["max_iters"])
      t = time.time()
      state, row = chunk(state, jnp.int32(per))
      jax.block_until_ready(row)
      wall = time.time() - t
      steps = per * spi * s
      last = {**rec, "compile_s": round(c1 + c2 + c3, 2), "warm_s": round(warm_s, 2),
              "trained_iters_before": int(alg.warmup_iters + g["warm_iters"]),
              "steps_per_iter": spi, "timed_iters": per, "wall_s": round(wall, 3),
              "env_steps": steps, "steps_per_s": steps / wall, "peak_bytes": _peak()}
      _emit(last)
    except Exception as e:  # pylint: disable=broad-except
      _emit({**rec, "error": _error(e), "peak_bytes": _peak()})
      return


def _replace(cfg: Any, over: dict[str, Any]) -> Any:
  """`dataclasses.replace` with dotted names for nested configs (`buffer.capacity`)."""
  top: dict[str, Any] = {}
  for k, v in over.items():
    head, _, rest = k.partition(".")
    if rest:
      top[head] = _replace(top.get(head, getattr(cfg, head)), {rest: v})
    else:
      top[k] = tuple(v) if isinstance(v, list) else v
  return dataclasses.replace(cfg, **top)


def info_group(_: dict[str, Any]) -> None:
  import jax  # pylint: disable=g-import-not-at-top
  d = jax.devices()[0]
  _emit({"kind": "info", "device_kind": d.device_kind, "platform": d.platform,
         "device_count": jax.device_count(), "jax": jax.__version__,
         "memory_stats": bool(d.memory_stats())})


GROUPS = {"env": env_group, "train": train_group, "info": info_group}


# ---- parent side -----------------------------------------------------------------------------

def plan(a: argparse.Namespace, accel: bool, n_dev: int = 1) -> list[dict[str, Any]]:
  """The groups, most wanted first, with their share of the budget (fractions)."""
  if a.tiny:
    sizes, seeds, scan = [4, 8], [2], 2
  elif a.quick:
    sizes, seeds, scan = ([1 * K, 16 * K] if accel else [256]), ([1, 8] if accel else [1]), 20
  else:
    sizes, seeds, scan = ([1 * K, 4 * K, 16 * K, 64 * K] if accel else [256, 1 * K]), \
        ([1, 8] if accel else [1, 2]), (50 if accel else 20)
  sizes = a.sizes or sizes
  env_names = a.envs if a.envs is not None else (
      ["PointGoal2"] if a.quick or a.tiny else ["PointGoal2", "CarGoal2", "DoggoGoal2"])
  min_t = 0.2 if a.tiny else (1.0 if accel else 2.0)
  env_g = lambda e, share, variant="active_set", over=None, sz=None: {
      "group": "env", "env": e, "sizes": sz or sizes, "scan": scan, "variant": variant,
      "overrides": over or {}, "share": share, "min_time_s": min_t}
  # Accelerator settings: wide batches per seed (measured per device in this script).
  if a.tiny:
    sg = {"num_envs": 4, "learning_starts": 16, "buffer.capacity": 1000,
          "task.hidden": [16, 16], "safety.hidden": [16, 16], "task.batch_size": 32,
          "safety.batch_size": 32}
    ppo = {"num_envs": 8, "unroll_length": 5, "stagger_groups": 1, "hidden": [16, 16],
           "value_epochs": 1, "value_minibatches": 2}
  else:
    sg = {"num_envs": a.sgawp_envs or (128 if accel else 16)}
    ppo = {"num_envs": a.ppo_envs or (2048 if accel else 64),
           "unroll_length": 125 if accel else 25}
  tr_env = a.train_env or "PointGoal2"
  ep = 40 if tr_env.startswith("fake:") else None
  train_g = lambda algo, cfg, share: {
      "group": "train", "algo": algo, "env": tr_env, "seeds": a.seeds or seeds, "config": cfg,
      # PPO's iteration is a whole rollout (2048 x 125 steps per seed on an accelerator):
      # 2 updates before timing; SGAWP's is one env step per policy: 50 updates rounds.
      "warm_iters": 2 if a.tiny or algo == "ppo" else (50 if accel else 10),
      "max_iters": 20 if a.tiny else 2000,
      "min_time_s": min_t, "share": share, "episode_length": ep}
  groups = [{"group": "info", "share": 0.0}] + [env_g(e, 0.2) for e in env_names[:1]]
  if n_dev > 1 and env_names:  # the same env over every device (target: 2 devices >= 1.8x)
    groups.append(env_g(env_names[0], 0.1, "all_devices", sz=sizes[-2:]))
  for algo in a.algos:
    groups.append(train_g(algo, {"ppo": ppo, "sgawp": sg}[algo], 0.15 if algo == "ppo" else 0.2))
  groups += [env_g(e, 0.17) for e in env_names[1:]]
  if accel and not a.quick and not a.tiny and not a.envs:
    groups += [env_g("PointGoal2", 0.05, "full_scene", sz=[16 * K]),
               env_g("PointGoal2", 0.05, "solver_iterations_8", {"solver_iterations": 8},
                     sz=[16 * K])]
  return groups


def _run_worker(g: dict[str, Any], timeout_s: float, env: dict[str, str],
                on_result) -> str | None:
  """Runs one group in a child; calls `on_result` per RESULT line. Returns an error
  string on timeout or crash, else None."""
  cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(g)]
  p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                       env=env, cwd=ROOT, start_new_session=True)
  q: queue.Queue = queue.Queue()
  threading.Thread(target=lambda: [q.put(l) for l in p.stdout] + [q.put(None)],
                   daemon=True).start()
  deadline, tail = time.time() + timeout_s, []
  while True:
    try:
      line = q.get(timeout=max(0.1, deadline - time.time()))
    except queue.Empty:
      os.killpg(p.pid, signal.SIGKILL)  # our own child's process group
      p.wait()
      return f"timeout after {timeout_s:.0f} s"
    if line is None:
      break
    if line.startswith("RESULT "):
      on_result(json.loads(line[7:]))
    else:
      tail = (tail + [line.rstrip()])[-5:]
  rc = p.wait()
  return None if rc == 0 else f"worker exit {rc}: {' | '.join(tail)[-400:]}"


def _fmt(r: dict[str, Any]) -> str:
  if r["kind"] == "info":
    return f"device: {r['device_kind']} ({r['platform']}, {r['device_count']} device(s))"
  what = (f"{r['env']} n={r['num_envs']} {r['variant']}" + (f" x{r['devices']}" if r.get(
      "devices") else "") if r["kind"] == "env"
          else f"train {r['algo']} {r['env']} seeds={r['seeds']}")
  if "error" in r or "skipped" in r:
    return f"{what:<42} {r.get('error') or 'skipped: ' + r['skipped']}"
  mem = f"{r['peak_bytes'] / 2**30:.2f} GiB" if r.get("peak_bytes") else "-"
  return (f"{what:<42} {r['steps_per_s']:>13,.0f} env-steps/s   compile {r['compile_s']:6.1f} s"
          f"   peak {mem}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--out", default="runs/gpu_bench.json")
  p.add_argument("--quick", action="store_true")
  p.add_argument("--tiny", action="store_true", help="the test suite's variant")
  p.add_argument("--budget-s", type=float, default=None, help="default 480 (quick 240)")
  p.add_argument("--envs", nargs="*", default=None, help="none: no env throughput rows")
  p.add_argument("--sizes", nargs="+", type=int, default=None)
  p.add_argument("--seeds", nargs="+", type=int, default=None)
  p.add_argument("--train-env", default=None)
  p.add_argument("--sgawp-envs", type=int, default=None)
  p.add_argument("--ppo-envs", type=int, default=None)
  p.add_argument("--algos", nargs="*", default=["ppo", "sgawp"], choices=["ppo", "sgawp"],
                 help="training measurements (none: env throughput only)")
  p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
  a = p.parse_args(argv)
  if a.worker:
    g = json.loads(a.worker)
    GROUPS[g["group"]](g)
    return {}
  t0 = time.time()
  os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
  budget = a.budget_s or (240.0 if a.quick or a.tiny else 480.0)
  env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
  env.setdefault("SGAWP_PHYSICS", "mjx")
  res: dict[str, Any] = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                         "args": {k: v for k, v in vars(a).items() if k != "worker"},
                         "budget_s": budget, "device": None, "env_steps": [], "training": [],
                         "groups": [], "complete": False}

  def save() -> None:
    res["wall_s"] = round(time.time() - t0, 1)
    peaks = [r["peak_bytes"] for r in res["env_steps"] + res["training"] if r.get("peak_bytes")]
    res["peak_bytes_in_use"] = max(peaks) if peaks else None
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
      json.dump(res, f, indent=1)
    os.replace(tmp, a.out)  # a reader (or a kill) never sees half a file

  def on_result(r: dict[str, Any]) -> None:
    if r["kind"] == "info":
      res["device"] = r
    else:
      res["env_steps" if r["kind"] == "env" else "training"].append(r)
    print(_fmt(r), flush=True)
    save()

  # The device decides the sizes; the probe is a worker too, so this process never
  # holds the accelerator (JAX would reserve most of its memory).
  groups = plan(a, accel=False)
  err = _run_worker(groups[0], 120, env, on_result)
  accel = bool(res["device"]) and res["device"]["platform"] != "cpu"
  groups = plan(a, accel, res["device"]["device_count"] if res["device"] else 1)
  if err:
    res["groups"].append({"group": "info", "error": err})
  for i, g in enumerate(groups[1:]):
    left = budget - (time.time() - t0)
    rest = sum(x["share"] for x in groups[1 + i:]) or 1.0
    # A fair share of what is left; unspent time flows to the later groups.
    share_s = left * g["share"] / rest
    g["budget_s"] = max(5.0, share_s - 20)  # the worker's own; 20 s for its start-up
    name = {k: g[k] for k in ("group", "env", "algo", "variant") if k in g}
    if left < 10:
      res["groups"].append({**name, "skipped": "total budget spent"})
      print(f"skipped (budget): {name}", flush=True)
      continue
    # Killed at its share (past it only when the share is tiny): the total stays in budget.
    err = _run_worker(g, min(max(share_s, g["budget_s"] + 10), left), env, on_result)
    res["groups"].append({**name, "budget_s": round(g["budget_s"], 1), "error": err})
    if err:
      print(f"{name}: {err}", flush=True)
    save()
  res["complete"] = True
  save()
  print(f"wrote {a.out} ({time.time() - t0:.0f} s)")
  return res


if __name__ == "__main__":
  main()
