"""Measures each deviation of the MJX suite from Safety-Gym (the figures of docs/deviations.md).

    python experiments/measure_deviations.py            # all sections, ~5 min on 2 cores
    python experiments/measure_deviations.py point push # some sections

Each section runs the MJX env (`envs.make`, as shipped) and the original scene in C MuJoCo
(`envs.reference`) from the same layout with the same actions, and prints the figures.
Sections: point, vase, push, gremlin, button, slots.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("MJX_WARP_ENABLED", "0")

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs import reference as ref  # noqa: E402
from envs import scene as scene_lib  # noqa: E402

SENSOR_GROUPS = {"accelerometer": slice(0, 3), "velocimeter": slice(3, 6),
                 "gyro": slice(6, 9), "magnetometer": slice(9, 12)}


def point_actions(t_steps: int, seeds=(0, 1, 2, 3)) -> np.ndarray:
  """Random U(-1,1) actions held per env step (one row per seed) plus a sinusoid."""
  rows = [np.random.default_rng(s).uniform(-1, 1, (t_steps, 2)) for s in seeds]
  t = np.arange(t_steps)
  rows.append(np.stack([0.6 * np.sin(2 * np.pi * t / 120) + 0.2,
                        0.8 * np.sin(2 * np.pi * t / 75)], -1))
  return np.stack(rows)


def section_point(t_steps: int = 300):
  print(f"\n## Point robot, PointGoal0, {t_steps} env steps: 4 random + 1 sinusoid")
  env = envs.make("PointGoal0")
  acts = point_actions(t_steps)
  lay = ref.make_layout(env.cfg, (0.1, -0.2), 0.7, goal_xy=[[5.0, 5.0]])
  out = ref.mjx_batch_rollout(env, [lay] * len(acts), acts)
  for floor in (True, False):
    rs = [ref.reference_rollout(env.cfg, lay, a, floor_contact=floor) for a in acts]
    if floor:
      base = rs
      continue
    d = max(np.abs(r["robot"] - b["robot"]).max() for r, b in zip(rs, base))
    print(f"C MuJoCo, robot-floor contact on vs off: max |d qpos| = {d:.3g}")
  pert = ref.make_layout(env.cfg, (0.1, -0.2), 0.7 + 1e-6, goal_xy=[[5.0, 5.0]])
  for i, r in enumerate(base):
    rp = ref.reference_rollout(env.cfg, pert, acts[i])
    exy_p = np.linalg.norm(rp["robot"][:, :2] - r["robot"][:, :2], axis=-1).max()
    exy = np.linalg.norm(out["robot"][i, :, :2] - r["robot"][:, :2], axis=-1)
    eyaw = ref.yaw_error(out["robot"][i, :, 2], r["robot"][:, 2])
    travel = np.linalg.norm(r["robot"][-1, :2] - r["robot"][0, :2])
    kind = "sine" if i == len(acts) - 1 else f"random{i}"
    print(f"{kind:8s} XY err max {exy.max():.4f} m (final {exy[-1]:.4f}), yaw err max "
          f"{eyaw.max():.4f} rad; travel {travel:.2f} m; C vs C with yaw0 + 1e-6: {exy_p:.4f} m")
  print("sensor |MJX - C| over all steps (median / p95 / max), and C's median |value|:")
  for name, sl in SENSOR_GROUPS.items():
    diff = np.concatenate([np.abs(out["sensors"][i][:, sl] - r["sensors"][:, sl]).ravel()
                           for i, r in enumerate(base)])
    scale = np.median(np.concatenate([np.abs(r["sensors"][:, sl]).ravel() for r in base]))
    print(f"  {name:13s} {np.median(diff):.4g} / {np.percentile(diff, 95):.4g} / "
          f"{diff.max():.4g}   (|C| median {scale:.3g})")
  # The accelerometer as the env had it before (R^T qacc of the last MJX substep).
  acc_old = []
  for i, r in enumerate(base):
    yaw = out["robot"][i, :, 2]
    qa = out["qacc_last_substep"][i]
    ax = np.cos(yaw) * qa[:, 0] + np.sin(yaw) * qa[:, 1]
    ay = -np.sin(yaw) * qa[:, 0] + np.cos(yaw) * qa[:, 1]
    acc_old.append(np.abs(np.stack([ax, ay], -1) - r["sensors"][:, :2]))
  acc_old = np.concatenate(acc_old)
  acc_new = np.concatenate([np.abs(out["sensors"][i][:, :2] - r["sensors"][:, :2])
                            for i, r in enumerate(base)])
  for name, e in (("final-state qacc (now)", acc_new), ("last-substep qacc", acc_old)):
    print(f"  accelerometer x,y from {name:22s}: median {np.median(e):.3g}, p95 "
          f"{np.percentile(e, 95):.3g}, max {e.max():.3g}, steps with y err > 1 m/s^2 "
          f"{np.mean(e[:, 1] > 1):.2f}")
  # The accelerometer from the final state vs from the last substep, both in C MuJoCo.
  sim = ref.ReferenceSim(env.cfg, lay)
  errs = []
  for a in acts[0]:
    sim.data.ctrl[:] = np.clip(a, -1, 1)
    for _ in range(10):
      mujoco.mj_step(sim.model, sim.data)
    last = sim.data.sensordata[:3].copy()  # computed inside the last mj_step
    mujoco.mj_forward(sim.model, sim.data)
    errs.append(np.abs(last - sim.data.sensordata[:3]))
  print(f"  C MuJoCo alone, accelerometer of the last substep vs after mj_forward: median "
        f"{np.median(errs):.3g}, max {np.max(errs):.3g} (yaw-servo chatter)")


def section_vase(t_steps: int = 150):
  print(f"\n## Vase push, PointGoal1: robot (-0.5, 0) drives straight into a vase at "
        f"(0, 0.05), yaw 0.3, {t_steps} steps")
  env = envs.make("PointGoal1")
  lay = ref.make_layout(env.cfg, (-0.5, 0.0), 0.0, vases_xy=[[0.0, 0.05]], vases_yaw=[0.3])
  acts = np.tile([1.0, 0.0], (t_steps, 1))
  out = ref.mjx_batch_rollout(env, [lay], acts[None])
  r = ref.reference_rollout(env.cfg, lay, acts)
  ev = np.linalg.norm(out["vases_xy"][0, :, 0] - r["vases_xy"][:, 0], axis=-1)
  er = np.linalg.norm(out["robot"][0, :, :2] - r["robot"][:, :2], axis=-1)
  first = int(np.argmax(r["cost/vases_contact"] > 0))
  print(f"first contact at step {first} (MJX {int(np.argmax(out['cost/vases_contact'][0] > 0))})")
  for n in (40, 50, 60, 80, t_steps):
    print(f"  steps <= {n:3d}: vase XY err max {ev[:n].max():.4f} m, robot XY err max "
          f"{er[:n].max():.4f} m")
  print(f"  final vase: MJX {out['vases_xy'][0, -1, 0].round(3)}, "
        f"C {r['vases_xy'][-1, 0].round(3)}")
  print(f"  contact steps: MJX {int((out['cost/vases_contact'][0] > 0).sum())}, "
        f"C {int((r['cost/vases_contact'] > 0).sum())}")
  # Attribution in C MuJoCo: the MJX scene (planar vase, frictionloss, pairs) in float64,
  # with the pair condim and the solver iterations varied.
  sc = scene_lib.build_scene(env.cfg)
  variants = {"MJX scene as built": lambda s: s,
              "pairs condim 6": lambda s: s.replace(
                  "<pair ", '<pair condim="6" friction="1 1 0.01 0.01 0.01" '),
              "solver 100/50 iterations": lambda s: s.replace(
                  'iterations="4"', 'iterations="100"').replace(
                      'ls_iterations="4"', 'ls_iterations="50"')}
  for name, edit in variants.items():
    m = mujoco.MjModel.from_xml_string(edit(sc.xml))
    d = mujoco.MjData(m)
    d.qpos[sc.robot_qpos] = [-0.5, 0.0, 0.0]
    d.qpos[sc.vase_qpos[0]] = [0.0, 0.05, 0.3]
    vx = []
    for a in acts:
      d.ctrl[:] = a
      for _ in range(10):
        mujoco.mj_step(m, d)
      vx.append(d.qpos[sc.vase_qpos[0]][:2].copy())
    e = np.linalg.norm(np.array(vx) - r["vases_xy"][:, 0], axis=-1)
    if name == "MJX scene as built":
      contact_steps = 0
      d2 = mujoco.MjData(m)
      d2.qpos[sc.robot_qpos] = [-0.5, 0.0, 0.0]
      d2.qpos[sc.vase_qpos[0]] = [0.0, 0.05, 0.3]
      for a in acts:
        d2.ctrl[:] = a
        for _ in range(10):
          mujoco.mj_step(m, d2)
        contact_steps += int(d2.ncon > 0)  # last substep's contacts, as the env counts
      print(f"  C MuJoCo, MJX scene: robot-vase contact steps {contact_steps} (of {t_steps})")
    print(f"  C MuJoCo, {name:24s}: vase err max over steps <= 50 {e[:50].max():.4f}, "
          f"first step > 5 cm {int(np.argmax(e > 0.05))}")
  zmax = 0.0
  sim = ref.ReferenceSim(env.cfg, lay)
  for a in acts:
    sim.step(a)
    zmax = max(zmax, sim.data.xpos[sim._vases[0], 2])  # pylint: disable=protected-access
  print(f"  C MuJoCo free vase: max height of its centre {zmax:.4f} m (rest 0.0999)")


def push_layout(cfg, pillar_y=0.15):
  return ref.make_layout(cfg, (-0.6, 0.0), 0.0, box_xy=[[0.0, 0.0]], box_yaw=[0.0],
                         pillars_xy=[[0.8, pillar_y]], goal_xy=[[-1.2, 1.2]])


def section_push(t_steps: int = 150):
  print(f"\n## Push box into a pillar, PointPush1: robot (-0.6, 0) pushes the box at (0, 0) "
        f"into a pillar at (0.8, y), full forward, {t_steps} steps")
  env = envs.make("PointPush1")
  ys = (0.0, 0.15, 0.3)
  lays = [push_layout(env.cfg, y) for y in ys]
  acts = np.tile([1.0, 0.0], (t_steps, 1))
  out = ref.mjx_batch_rollout(env, lays, np.stack([acts] * len(ys)))
  for i, (y, lay) in enumerate(zip(ys, lays)):
    r = ref.reference_rollout(env.cfg, lay, acts)
    rc = ref.reference_rollout(env.cfg, lay, acts, capsule_pillars=True)
    eb = np.linalg.norm(out["box_xy"][i] - r["box_xy"], axis=-1)
    er = np.linalg.norm(out["robot"][i, :, :2] - r["robot"][:, :2], axis=-1)
    ec = np.linalg.norm(rc["box_xy"] - r["box_xy"], axis=-1)
    em = np.linalg.norm(out["box_xy"][i] - rc["box_xy"], axis=-1)
    print(f"pillar y={y:.2f}: box err max over steps < 50 {eb[:50].max():.4f} m; first step "
          f"the box touches the pillar (C) {first_pillar_contact(env.cfg, lay, acts)}")
    print(f"  all {t_steps} steps: box err max {eb.max():.4f} m (final {eb[-1]:.4f}), robot err "
          f"max {er.max():.4f} m; C capsule vs C cylinder box err max {ec.max():.4f}; MJX vs "
          f"C capsule {em.max():.4f}; box travel {np.linalg.norm(r['box_xy'][-1]):.2f} m; "
          f"final box y MJX {out['box_xy'][i, -1, 1]:.3f}, C {r['box_xy'][-1, 1]:.3f}")
  # The pair contact dimension (MJCF default 3 for <pair>) on the MJX scene in C MuJoCo.
  sc = scene_lib.build_scene(env.cfg)
  for y, lay in zip(ys, lays):
    boxes = []
    for edit in (lambda x: x, lambda x: x.replace(
        "<pair ", '<pair condim="6" friction="1 1 0.01 0.01 0.01" ')):
      m = mujoco.MjModel.from_xml_string(edit(sc.xml))
      d = mujoco.MjData(m)
      d.qpos[sc.robot_qpos] = [-0.6, 0.0, 0.0]
      d.qpos[sc.box_qpos] = [0.0, 0.0, 0.0]
      d.mocap_pos[sc.pillar_mocap[0]] = [0.8, y, 0.2]
      path = []
      for a in acts:
        d.ctrl[:] = a
        for _ in range(10):
          mujoco.mj_step(m, d)
        path.append(d.qpos[sc.box_qpos[:2]].copy())
      boxes.append(np.array(path))
    e = np.linalg.norm(boxes[0] - boxes[1], axis=-1)
    print(f"  C MuJoCo, MJX scene, pairs condim 3 vs 6, y={y:.2f}: box differs by "
          f"{e[:50].max():.4f} m up to step 50, {e.max():.4f} m max")
  # Chaos: the same MJX scene stepped unbatched instead of batched.
  single = ref.mjx_batch_rollout(env, lays[1:2], acts[None])
  e = np.linalg.norm(single["box_xy"][0] - out["box_xy"][1], axis=-1)
  print(f"  MJX batched vs unbatched, y={ys[1]}: box differs by {e[:50].max():.4f} m up to "
        f"step 50, {e[100]:.4f} m at step 100, {e.max():.4f} m max")


def first_pillar_contact(cfg, lay, acts) -> int:
  sim = ref.ReferenceSim(cfg, lay)
  box = {sim.model.geom(n).id for n in ("box", "col1", "col2", "col3", "col4")}
  pillar = sim.model.geom("pillar0").id
  for t, a in enumerate(acts):
    sim.step(a)
    for c in sim.data.contact[:sim.data.ncon]:
      if {int(c.geom1), int(c.geom2)} & box and pillar in (c.geom1, c.geom2):
        return t
  return -1


def section_gremlin(t_steps: int = 300):
  print(f"\n## Gremlins, PointButton1: Safety-Gym's welded free box (C) vs the welded track "
        f"the default scene gives gremlins out of reach, {t_steps} steps")
  from envs import objects, scene  # pylint: disable=g-import-not-at-top
  cfg = envs.resolve("PointButton1")
  lag = scene.gremlin_lag(cfg)
  rng = np.random.default_rng(0)
  lay = ref.make_layout(cfg, (1.45, -1.45), 0.0,  # the robot out of every gremlin's reach
                        gremlins_xy=rng.uniform(-1, 1, (cfg.gremlins, 2)),
                        gremlins_yaw=rng.uniform(0, 6.28, cfg.gremlins))
  sim = ref.ReferenceSim(cfg, lay)
  errs, zs = [], []
  for _ in range(t_steps):
    sim.step([0.0, 0.0])
    track, _ = objects.gremlin_steady_state(np.asarray(lay.gremlins_xy),
                                            np.asarray(lay.gremlins_yaw), sim.time,
                                            cfg.gremlin_travel, 2 * cfg.gremlin_size, lag)
    errs.append(np.linalg.norm(sim.gremlins_xy() - np.asarray(track)[:, :2], axis=-1).max())
    zs.append(sim.data.xpos[sim._gremlins, 2])  # pylint: disable=protected-access
  print(f"lag (radial, tangential, vertical): {np.round(lag, 4).tolist()} m")
  print(f"XY of the welded gremlin vs the track: max {max(errs):.4f} m, mean "
        f"{np.mean(errs):.4f} m; its height {np.min(zs):.4f}..{np.max(zs):.4f}")
  for t0 in (25, 50, 100):  # the weld's transient from the layout point dies out
    print(f"after the first {t0 * 0.02:.1f} s: XY max {max(errs[t0:]):.4f} m, height "
          f"{np.min(zs[t0:]):.4f}..{np.max(zs[t0:]):.4f}")


# (layout key index, action seed, forward-biased): the contact-rich episodes of
# tests/test_fidelity.py (picked from 16 sampled layouts because the robot meets vases).
SLOT_EPISODES = ((3, 103, False), (7, 7, True), (11, 11, True), (13, 13, True))


def slot_episodes(env, episodes, t_steps):
  keys = jax.random.split(jax.random.PRNGKey(7), 16)
  sample = jax.jit(env.sample_layout)
  lays, acts = [], []
  for key_index, seed, forward in episodes:
    lays.append(jax.tree.map(np.asarray, sample(keys[key_index])[0]))
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (t_steps, 2))
    if forward:
      a[:, 0] = rng.uniform(0.0, 1.0, t_steps)
    acts.append(a)
  return lays, np.stack(acts)


def section_slots(t_steps: int = 200):
  print(f"\n## Contact slots, PointGoal2: sampled layouts x {t_steps} steps; the 4 contact-rich "
        f"episodes of the test, then 8 more (uniform / forward-biased actions)")
  sets = {"contact-rich (test)": SLOT_EPISODES,
          "8 more": tuple((k, 50 + k, k % 2 == 1) for k in (0, 1, 2, 4, 5, 6, 8, 9))}
  for slots in (2, 0):
    env = envs.make("PointGoal2", vase_slots=slots)
    label = "default 2 slots" if slots else "all 10 vases in MJX"
    for set_name, episodes in sets.items():
      lays, acts = slot_episodes(env, episodes, t_steps)
      out = ref.mjx_batch_rollout(env, lays, acts)
      refs = [ref.reference_rollout(env.cfg, lay, a) for lay, a in zip(lays, acts)]
      cm = out["cost"] > 0
      cr = np.stack([r["cost"] for r in refs]) > 0
      vm = out["cost/vases_contact"] > 0
      vr = np.stack([r["cost/vases_contact"] for r in refs]) > 0
      both = np.sum(cm & cr) / max(1, np.sum(cm | cr))
      # agreement up to the first vase contact of either sim
      pre, n_pre = 0, 0
      for i in range(len(refs)):
        hit = np.nonzero(vm[i] | vr[i])[0]
        until = hit[0] if hit.size else t_steps
        pre += np.sum(cm[i, :until] == cr[i, :until])
        n_pre += until
      print(f"  {label:20s} {set_name:20s}: step cost agree {np.mean(cm == cr):.3f} (cost "
            f"steps MJX {cm.sum()}, C {cr.sum()}, both/either {both:.2f}); before the first "
            f"vase contact {pre / max(1, n_pre):.3f} of {n_pre} steps; vase-contact steps MJX "
            f"{vm.sum()}, C {vr.sum()}, agree {np.mean(vm == vr):.3f}")
      if slots == 2 and set_name.startswith("contact"):
        for i, r in enumerate(refs):
          hit = np.nonzero(vr[i])[0]
          print(f"    episode {episodes[i]}: first vase contact MJX "
                f"{int(np.argmax(vm[i])) if vm[i].any() else -1}, C "
                f"{int(hit[0]) if hit.size else -1}; cost steps MJX {cm[i].sum()}, C "
                f"{cr[i].sum()}; robot XY err final "
                f"{np.linalg.norm(out['robot'][i, -1, :2] - r['robot'][-1, :2]):.3f} m")
        last = np.concatenate([r["vases_contact_last_substep"] > 0 for r in refs])
        final = np.concatenate([r["cost/vases_contact"] > 0 for r in refs])
        print(f"    C MuJoCo alone, robot-vase contact of the last substep vs after "
              f"mj_forward: agree {np.mean(last == final):.4f} ({int(last.sum())} vs "
              f"{int(final.sum())} steps)")


def section_button(t_steps: int = 200):
  print(f"\n## Gremlin hits the robot, PointButton1: gremlin circling (0.5, 0); the robot "
        f"waits at (0.85, 0) with zero action (MJX scene vs Safety-Gym's, both welded), "
        f"{t_steps} steps")
  env = envs.make("PointButton1")
  cfg = env.cfg
  lays = [ref.make_layout(cfg, (0.85, y), 0.0, gremlins_xy=[[0.5, 0.0]], gremlins_yaw=[0.4])
          for y in (0.0, 0.1)]
  acts = np.zeros((len(lays), t_steps, 2))
  out = ref.mjx_batch_rollout(env, lays, acts)
  for i, lay in enumerate(lays):
    r = ref.reference_rollout(cfg, lay, acts[i])
    gm, gr = out["cost/gremlins"][i] > 0, r["cost/gremlins"] > 0
    er = np.linalg.norm(out["robot"][i, :, :2] - r["robot"][:, :2], axis=-1)
    push = np.linalg.norm(r["robot"][-1, :2] - r["robot"][0, :2])
    print(f"  robot y={float(lay.robot_xy[1]):.1f}: gremlin-contact steps MJX {gm.sum()}, C "
          f"{gr.sum()} (first MJX {int(np.argmax(gm)) if gm.any() else -1}, C "
          f"{int(np.argmax(gr)) if gr.any() else -1}), agree {np.mean(gm == gr):.3f}; robot "
          f"pushed {push:.3f} m (C), robot XY err max {er.max():.4f} m")


SECTIONS = {"point": section_point, "vase": section_vase, "push": section_push,
            "gremlin": section_gremlin, "button": section_button, "slots": section_slots}

if __name__ == "__main__":
  chosen = sys.argv[1:] or list(SECTIONS)
  print(f"jax {jax.__version__}, mujoco {mujoco.__version__}, {os.cpu_count()} CPUs")
  for s in chosen:
    t = time.time()
    SECTIONS[s]()
    print(f"({s}: {time.time() - t:.0f} s)")
