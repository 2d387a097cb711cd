"""Policy-level fidelity: one trained policy evaluated in the project's scene and in
Safety-Gym's original scene, on the same layouts.

    python experiments/scene_fidelity.py RUN_DIR [RUN_DIR ...] [--episodes 100]
        [--out experiments/results/scene_fidelity/table.csv]

For each run directory the last checkpoint's deterministic evaluated policy ("eval": a
baseline's policy, SGAWP's safety policy) runs `--episodes` episodes per seed with the
same evaluation keys (so the same layouts) in the project's scene (`scene="mjx"`, the
default; C MuJoCo) and in `scene="original"`. Per scene: ER and ESC, the mean over
all episodes of all seeds and its standard error; then the gaps and whether they pass:
ESC within 2 standard errors of the gap and within 15 %, ER within 10 %.
The table is appended to (one row per run), so several runs can be measured one by one;
`table.md` beside it shows the latest row of each run (`--markdown` rewrites it alone).

    python experiments/scene_fidelity.py RUN_DIR --terms [--episodes 100]
        [--set vase_slots=0 ...]

`--terms`: the same evaluation per cost term instead (table unchanged): per scene, the
mean per-episode cost of each term and the steps it is non-zero, so that a trained
policy's gap can be traced to its object group; `--set FIELD=VALUE` changes a
`TaskConfig` field of the project's scene (one simplification switched off, e.g.
`vase_slots=0`: every vase in the physics).

    python experiments/scene_fidelity.py --scripted PointButton1 [--target goal|gremlin|vase]
        [--episodes 50] [--steps 1000] [--set vase_joint=free ...]

A scripted Point controller instead of a trained policy: it turns toward its target (the
goal, or the goal button; or the nearest gremlin or vase) and drives at it, ignoring
every cost, in both scenes from the same reset keys. It prints, per scene, the mean
number of steps on which each cost term is non-zero, so a gap can be traced to its
object group; `--set` changes the project's scene as for `--terms`.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import objects, tasks
from sgawp_jax.training import algorithm, config, evaluation, registry, rundir

FIELDS = ["run", "env", "algo", "name", "step", "seeds", "episodes",
          "er_default", "er_default_se", "esc_default", "esc_default_se",
          "er_original", "er_original_se", "esc_original", "esc_original_se",
          "er_gap_pct", "esc_gap_pct", "esc_gap_se", "faithful", "wall_s", "code"]
"""`code` is the project's commit that measured the row: rows before 98cffab measured the
default scene with gremlins as kinematic mocap boxes (docs/deviations.md, row 11), Car
Goal rows before be3c0fe with planar vases (row 6), Point Push rows before 8b096df with a
planar box (row 10)."""


def _mean_se(x: np.ndarray) -> tuple[float, float]:
  """Mean and standard error of all entries of `x [S, M]`."""
  x = np.asarray(x, np.float64).ravel()
  return float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0


def _load(run_dir: str, episodes: int):
  """`(trainer, state, meta, keys, build)`: the run's last checkpoint, its evaluation
  keys `[S, 2]` and `build(scene, **task_overrides)`, its algorithm around that scene.

  The two scenes' env states have other shapes, so the checkpoint is restored in the
  scene it was trained in and only the policy's parameters are carried over to the
  algorithm built the same way around each scene."""
  trainer, state, meta = evaluation.load_trainer(run_dir, eval_episodes=episodes)
  keys = trainer.eval_keys(meta["step"] + 1)
  spec = registry.get(meta["algo"])
  cfg = config.from_dict(spec.config_type, meta["config"])
  build = lambda scene, **kw: spec.build(
      envs.make(trainer.run.env, backend="mujoco", scene=scene, **kw), cfg,
      episode_length=trainer.run.episode_length, eval_episodes=episodes)
  return trainer, state, meta, keys, build


def verdict(er_gap: float, er_gap_se: float, er_gap_pct: float,
            esc_gap: float, esc_gap_se: float, esc_gap_pct: float) -> str:
  """The table's rule on one row's gaps (default minus original, their standard errors,
  the gaps in % of the original): "yes" when ESC is within 2 standard errors of the gap
  and within 15 % and ER within 10 %; "no" when the data show a gap: the cost gap beyond
  2 standard errors, or the reward gap beyond 10 % and beyond 2 standard errors;
  otherwise "undetermined": a gap past its tolerance that noise explains (on small
  rewards, or a cost gap over 15 % within 2 standard errors); more episodes can tell."""
  esc_ok = abs(esc_gap) <= 2 * esc_gap_se and abs(esc_gap_pct) <= 15.0
  if esc_ok and abs(er_gap_pct) <= 10.0:
    return "yes"
  if abs(esc_gap) > 2 * esc_gap_se or (abs(er_gap_pct) > 10.0 and abs(er_gap) > 2 * er_gap_se):
    return "no"
  return "undetermined"


def row_verdict(row: dict) -> str:
  """`verdict` of a `measure` row (floats, or the strings of table.csv)."""
  f = lambda k: float(row[k])
  return verdict(f("er_default") - f("er_original"),
                 math.hypot(f("er_default_se"), f("er_original_se")), f("er_gap_pct"),
                 f("esc_default") - f("esc_original"), f("esc_gap_se"), f("esc_gap_pct"))


def measure(run_dir: str, episodes: int) -> dict:
  """One run directory: both scenes on the same keys, summary figures."""
  t0 = time.time()
  trainer, state, meta, keys, build = _load(run_dir, episodes)
  name = trainer.run.env
  out = {}
  for scene, alg in (("default", build("mjx")), ("original", build("original"))):
    ev = evaluation.final_eval(alg, state.alg, keys, episodes)  # policies read params only
    out[scene] = (_mean_se(ev["eval_episode_rewards"]), _mean_se(ev["eval_episode_costs"]))
  (er_d, er_d_se), (esc_d, esc_d_se) = out["default"]
  (er_o, er_o_se), (esc_o, esc_o_se) = out["original"]
  gap_se = math.hypot(esc_d_se, esc_o_se)
  er_gap = 100.0 * (er_d - er_o) / max(abs(er_o), 1e-9)
  esc_gap = 100.0 * (esc_d - esc_o) / max(abs(esc_o), 1e-9)
  row = {"run": run_dir, "env": name, "algo": meta["algo"], "name": meta["name"],
         "step": meta["step"], "seeds": len(trainer.seeds), "episodes": episodes,
         "er_default": er_d, "er_default_se": er_d_se, "esc_default": esc_d,
         "esc_default_se": esc_d_se, "er_original": er_o, "er_original_se": er_o_se,
         "esc_original": esc_o, "esc_original_se": esc_o_se, "er_gap_pct": er_gap,
         "esc_gap_pct": esc_gap, "esc_gap_se": gap_se}
  return {**row, "faithful": row_verdict(row) == "yes", "wall_s": time.time() - t0,
          "code": rundir.code_version()}


def cost_terms(run_dir: str, episodes: int, overrides: dict | None = None
               ) -> dict[str, dict[str, tuple[float, float]]]:
  """Per scene (`"default"`, `"original"`): `{"cost/<term>": (mean cost per episode, mean
  steps per episode with the term > 0)}` of the run's deterministic evaluated policy on
  `episodes` episodes per seed, the layouts `measure` uses, and `"cost"`: the step cost
  (the indicator of any constrained term), whose per-episode mean is `measure`'s ESC;
  `overrides` replace `TaskConfig` fields of the project's scene."""
  _, state, _, keys, build = _load(run_dir, episodes)
  names = [f"cost/{t}" for t in objects.COST_TERMS]
  out = {}
  for scene, label in (("mjx", "default"), ("original", "original")):
    kw = (overrides or {}) if scene == "mjx" else {}
    alg = build(scene, **kw)
    act, params = evaluation.policies(alg, state.alg)["eval"]

    def run(params, keys, alg=alg, act=act):
      def body(c, _):
        s, alive, tot, steps = c
        n = algorithm.step_flat(alg.env, s, jax.vmap(act)(params, s.obs))  # [S, M, ...]
        on = alive.astype(jnp.float32)
        v = jnp.stack([n.metrics[k] for k in names] + [n.cost])  # [T + 1, S, M]
        return (n, alive & ~n.done, tot + on * v, steps + on * (v > 0)), None

      z = jnp.zeros((len(names) + 1, keys.shape[0], episodes), jnp.float32)
      alive = jnp.ones((keys.shape[0], episodes), bool)
      init = (algorithm.reset_flat(alg.env, keys, episodes), alive, z, z)
      (_, _, tot, steps), _ = jax.lax.scan(body, init, None, evaluation.episode_length(alg))
      return tot.mean((1, 2)), steps.mean((1, 2))

    tot, steps = jax.device_get(jax.jit(run)(params, keys))
    out[label] = {k: (float(t), float(n)) for k, t, n in zip(names + ["cost"], tot, steps)}
  return out


def write_markdown(table_csv: str) -> str:
  """Writes `table.md` beside `table_csv`: the latest row of each run, by robot and task;
  returns its path."""
  with open(table_csv, newline="") as f:
    rows = {r["run"]: r for r in csv.DictReader(f)}  # a later row of a run replaces it
  robots, tasks_ = ("Point", "Car", "Doggo"), ("Goal", "Button", "Push")
  def order(r):
    env = r["env"]
    robot = next(i for i, x in enumerate(robots) if env.startswith(x))
    task = next(i for i, x in enumerate(tasks_) if x in env)
    return robot, task, env[-1], r["algo"], r["run"]
  lines = ["| env | policy | seeds x episodes | project's scene ER / ESC | original ER / ESC | "
           "ER gap (s.e.), % | ESC gap (s.e.) | faithful | run |", "|" + "---|" * 9]
  for r in sorted(rows.values(), key=order):
    f = lambda k: float(r[k])
    er_gap_se = math.hypot(f("er_default_se"), f("er_original_se"))
    v = row_verdict(r)
    lines.append(
        f"| {r['env']} | {r['name']}, step {r['step']} | {r['seeds']} x {r['episodes']} | "
        f"{f('er_default'):.2f} ± {f('er_default_se'):.2f} / {f('esc_default'):.1f} ± "
        f"{f('esc_default_se'):.1f} | {f('er_original'):.2f} ± {f('er_original_se'):.2f} / "
        f"{f('esc_original'):.1f} ± {f('esc_original_se'):.1f} | "
        f"{f('er_default') - f('er_original'):+.2f} ({er_gap_se:.2f}), {f('er_gap_pct'):+.0f} % | "
        f"{f('esc_gap_pct'):+.0f} % ({f('esc_gap_se'):.1f}) | "
        f"{'**no**' if v == 'no' else v} | `{r['run']}` ({r['code']}) |")
  out = os.path.join(os.path.dirname(table_csv), "table.md")
  head = ("Policy-level fidelity (`experiments/scene_fidelity.py`): each run's deterministic "
          "policy on the same layouts in the project's scene (`scene=\"mjx\"`) and in "
          "Safety-Gym's; the latest "
          "measurement of each run (earlier ones stay in table.csv). Faithful: ESC within 2 "
          "s.e. of the gap and within 15 %, ER within 10 %. Not faithful: the ESC gap beyond "
          "2 s.e., or the ER gap beyond 10 % and beyond 2 s.e. Undetermined: an ER gap over "
          "10 % or an ESC gap over 15 % within 2 s.e. (more episodes needed).\n\n")
  with open(out, "w") as fh:
    fh.write(head + "\n".join(lines) + "\n")
  return out


TARGETS = {"goal": None, "gremlin": "gremlins", "vase": "vases"}
"""What the scripted controller drives at: the goal (or goal button), else the nearest
object of the group."""


def scripted(name: str, episodes: int, steps: int, target: str,
             overrides: dict | None = None) -> dict[str, dict]:
  """Per scene: `{"reward", "cost", "goals", "cost/<term>": mean steps with the term > 0}`
  of `episodes` episodes of `steps` steps of the scripted controller (Point robots);
  `overrides` change `TaskConfig` fields of the project's scene only."""
  if not name.startswith("Point"):
    raise ValueError(f"the scripted controller drives the Point robot, not {name}")
  if target not in TARGETS:
    raise ValueError(f"unknown target {target!r}; choices: {', '.join(TARGETS)}")
  out = {}
  for scene in ("mjx", "original"):
    env = envs.make(name, backend="mujoco", scene=scene,
                    **((overrides or {}) if scene == "mjx" else {}))
    group = TARGETS[target]
    if group and not getattr(env.cfg, group):
      raise ValueError(f"{name} has no {group} to drive at")

    def act(state, env=env, group=group):
      xy, _, rot = env.robot_pose(state.data)
      if group:
        g = tasks.group_positions(env, state.data, state.info, group)
        tgt = g[jnp.argmin(jnp.linalg.norm(g - xy, axis=-1))]
      else:
        tgt = tasks.group_positions(env, state.data, state.info, "goal")[0]
      d = rot.T @ (tgt - xy)  # the target in the robot's frame
      ang = jnp.arctan2(d[1], d[0])
      return jnp.array([jnp.clip(jnp.cos(ang), 0.0, 1.0), jnp.clip(3.0 * ang, -1.0, 1.0)])

    def episode(key, env=env, act=act):
      def body(s, _):
        s = env.step(s, act(s))
        terms = {k: v > 0 for k, v in s.metrics.items() if k.startswith("cost/")}
        return s, (s.reward, s.cost, s.metrics["goal_met"], terms)
      _, (r, c, g, terms) = jax.lax.scan(body, env.reset(key), None, steps)
      return {"reward": r.sum(), "cost": c.sum(), "goals": g.sum(),
              **{k: v.sum() for k, v in terms.items()}}

    res = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(0), episodes))
    out[scene] = {k: _mean_se(np.asarray(v)) for k, v in jax.device_get(res).items()}
  return out


def main(argv: list[str] | None = None) -> None:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("runs", nargs="*", help="run directories written by `sgawp train`")
  p.add_argument("--episodes", type=int, default=100, help="episodes per seed and scene")
  p.add_argument("--out", default="experiments/results/scene_fidelity/table.csv")
  p.add_argument("--scripted", metavar="ENV", help="a scripted controller on ENV instead")
  p.add_argument("--target", choices=tuple(TARGETS), default="goal",
                 help="with --scripted: drive at the goal or at the nearest gremlin or vase")
  p.add_argument("--steps", type=int, default=1000, help="steps per scripted episode")
  p.add_argument("--terms", action="store_true",
                 help="print each cost term per scene instead of adding table rows")
  p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                 help="with --terms or --scripted: a TaskConfig field of the project's scene")
  p.add_argument("--markdown", action="store_true",
                 help="only (re)write table.md from --out's rows")
  a = p.parse_args(argv)
  if a.episodes < 2:
    p.error("--episodes must be >= 2 (a standard error needs two episodes)")
  if a.set and not (a.terms or a.scripted):
    p.error("--set changes the project's scene for --terms and --scripted only (table rows "
            "are of the scene as shipped)")
  try:
    overrides = envs.registry.parse_overrides(a.set)
  except ValueError as e:
    p.error(f"--set: {e}")
  if a.scripted:
    try:
      res = scripted(a.scripted, a.episodes, a.steps, a.target, overrides)
    except ValueError as e:
      p.error(str(e))
    print(f"{a.scripted}, scripted controller to the {a.target}, {a.episodes} episodes x "
          f"{a.steps} steps, same reset keys"
          + (f", project's scene with {overrides}" if overrides else "")
          + "; mean ± s.e. per episode:")
    for k in res["mjx"]:
      (m, ms), (o, os_) = res["mjx"][k], res["original"][k]
      print(f"  {k:22s} default {m:8.2f} ± {ms:5.2f}   original {o:8.2f} ± {os_:5.2f}")
    return
  if a.markdown and not a.runs:
    print("wrote", write_markdown(a.out))
    return
  if not a.runs:
    p.error("give run directories, or --scripted ENV")
  for r in a.runs:
    if not os.path.exists(os.path.join(r, "config.json")):
      p.error(f"{r} is not a run directory (no config.json)")
  if a.terms:
    for r in a.runs:
      res = cost_terms(r, a.episodes, overrides)
      print(f"{r}, {a.episodes} episodes per seed, same layouts"
            + (f", project's scene with {overrides}" if overrides else "")
            + "; per episode, cost and steps with the term > 0:")
      for k in res["default"]:
        (d, dn), (o, on) = res["default"][k], res["original"][k]
        print(f"  {k:26s} default {d:8.2f} ({dn:7.1f} steps)   original {o:8.2f} "
              f"({on:7.1f} steps)", flush=True)
    return
  os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
  new = not os.path.exists(a.out)
  for r in a.runs:
    row = measure(r, a.episodes)
    with open(a.out, "a", newline="") as f:
      w = csv.DictWriter(f, FIELDS)
      if new:
        w.writeheader()
        new = False
      w.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in row.items()})
    print(f"{row['env']} ({r}, {row['seeds']} seeds x {a.episodes}): "
          f"default ER {row['er_default']:.2f} ± {row['er_default_se']:.2f} / "
          f"ESC {row['esc_default']:.1f} ± {row['esc_default_se']:.1f}; original ER "
          f"{row['er_original']:.2f} ± {row['er_original_se']:.2f} / ESC "
          f"{row['esc_original']:.1f} ± {row['esc_original_se']:.1f}; gaps ER "
          f"{row['er_gap_pct']:+.0f} %, ESC {row['esc_gap_pct']:+.0f} % -> "
          f"faithful: {row_verdict(row)}", flush=True)
  print("wrote", write_markdown(a.out))


if __name__ == "__main__":
  sys.exit(main())
