"""`sgawp render --run runs/x --out episode.mp4|gif`: one episode of a trained policy,
rendered offscreen with MuJoCo's renderer from the env's states.

    frames = render_episode(env, act, steps=200)        # uint8 [T, H, W, 3]
    write_video(frames, "episode.gif", fps=30)

What is drawn: the robot (and the Push box) from the state's `qpos` through the env's own
MjModel; every other object from the env state's layout (`state.info`): hazards (blue
discs), the goal (green), vases (teal boxes, at their simulated pose), pillars (grey),
buttons (orange; the goal button green), gremlins (purple, the welded bodies). The
MJX scene's *contact slots* (vase/gremlin/pillar/button bodies parked 50 m away or
holding the nearest few objects) are hidden: drawing from the layout shows every object
where the task has it, on either physics backend (`qpos`/`mocap_*` are the same fields
on `mjx.Data` and the C backend's `CData`).

GL: `MUJOCO_GL` if set, else EGL, then OSMesa (each probed in a fresh process); with
neither, `RenderUnavailable` says what to install. Nothing but rendering needs GL.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import os
import sys
from typing import Any, Callable, Sequence

import numpy as np

SLOT_PREFIXES = ("vase", "gremlin", "pillar", "button")
COLORS = {"hazard": (0.2, 0.3, 1.0, 0.5), "goal": (0.1, 0.9, 0.2, 0.6),
          "vase": (0.0, 0.8, 0.8, 1.0), "pillar": (0.5, 0.5, 0.6, 1.0),
          "button": (1.0, 0.5, 0.0, 1.0), "gremlin": (0.6, 0.1, 0.8, 1.0)}


class RenderUnavailable(RuntimeError):
  """No OpenGL backend for offscreen rendering."""


INSTALL_HINT = ("offscreen rendering needs EGL or OSMesa: `apt-get install -y libegl1 "
                "libgl1-mesa-dri` (EGL) or `apt-get install -y libosmesa6` (OSMesa), then "
                "retry (or set MUJOCO_GL to a backend that works)")


_PROBE = """
import os, sys
name = sys.argv[1]
os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = name
import importlib
ctx = importlib.import_module("mujoco." + name).GLContext(16, 16)
ctx.make_current()
ctx.free()
"""


def probe(name: str) -> str | None:
  """None if GL backend `name` makes a context in a fresh process, else why not.

  A fresh process because PyOpenGL binds its platform (`PYOPENGL_PLATFORM`) once, on its
  first import: after a failed EGL attempt in this process an OSMesa attempt would still
  run on EGL's bindings, so the fallback could never work in-process.
  """
  import subprocess  # pylint: disable=g-import-not-at-top
  try:
    r = subprocess.run([sys.executable, "-c", _PROBE, name], capture_output=True, text=True,
                       timeout=60)
  except (OSError, subprocess.SubprocessError) as e:
    return f"{type(e).__name__}: {e}"
  if r.returncode == 0:
    return None
  lines = [x for x in r.stderr.strip().splitlines() if x.strip()]
  return lines[-1] if lines else f"exit {r.returncode}"


def gl_backend() -> str:
  """Selects a working GL backend and returns its name; RenderUnavailable if none works.

  Candidates: `MUJOCO_GL` if it names one, else EGL then OSMesa; each is tried in a fresh
  process (`probe`) and the first that works is loaded here. `mujoco` binds its GL context
  class when first imported (envs imports it with GL disabled), so the chosen backend's
  class is installed into `mujoco.rendering.classic.gl_context` by hand.
  """
  global _BACKEND
  if _BACKEND:
    return _BACKEND
  want = os.environ.get("MUJOCO_GL", "").lower()
  tried = [want] if want in ("egl", "osmesa", "glfw") else ["egl", "osmesa"]
  if "OpenGL" in sys.modules:  # PyOpenGL is bound already: only its platform can work
    bound = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    tried = [n for n in tried if n == bound] or tried[:1]
  errors = []
  for name in tried:
    why = probe(name)
    if why is None:
      try:
        os.environ["PYOPENGL_PLATFORM"] = name
        cls = importlib.import_module(f"mujoco.{name}").GLContext
        ctx = cls(16, 16)
        ctx.make_current()
        ctx.free()
      except Exception as e:  # pylint: disable=broad-except
        why = f"{type(e).__name__}: {e}"
    if why is not None:
      errors.append(f"{name}: {why}")
      continue
    for mod in ("mujoco.rendering.classic.gl_context", "mujoco.gl_context"):
      if mod in sys.modules:
        sys.modules[mod].GLContext = cls
    os.environ["MUJOCO_GL"] = _BACKEND = name
    return name
  raise RenderUnavailable(f"{INSTALL_HINT}. Tried: {'; '.join(errors)}")


_BACKEND = ""


class Painter:
  """Draws env states into frames; one per env (holds the renderer and a model copy)."""

  def __init__(self, env: Any, height: int = 360, width: int = 480):
    import mujoco  # pylint: disable=g-import-not-at-top
    self.mj, self.env, self.cfg = mujoco, env, env.cfg
    # A copy: hiding the slot geoms must not touch the model the physics may use.
    self.model = copy.copy(env.mj_model)
    for g in range(self.model.ngeom):
      body = self.model.body(self.model.geom_bodyid[g]).name
      if body.startswith(SLOT_PREFIXES):
        self.model.geom_rgba[g, 3] = 0.0
    # The MJX scene has no lights of its own worth showing; a bright headlight does.
    self.model.vis.headlight.ambient[:] = (0.45, 0.45, 0.45)
    self.model.vis.headlight.diffuse[:] = (0.7, 0.7, 0.7)
    self.data = mujoco.MjData(self.model)
    self.renderer = mujoco.Renderer(self.model, height, width)
    self.camera = mujoco.MjvCamera()
    self.camera.lookat[:] = (0.0, 0.0, 0.0)
    self.camera.distance = 2.2 * float(self.cfg.extents) + 2.0
    self.camera.elevation, self.camera.azimuth = -65.0, 90.0

  def _geom(self, kind: str, shape: Any, size: Sequence[float], pos: Sequence[float],
            yaw: float = 0.0, rgba: Sequence[float] | None = None) -> None:
    scn = self.renderer.scene
    if scn.ngeom >= scn.maxgeom:
      return
    c, s = np.cos(yaw), np.sin(yaw)
    mat = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float).ravel()
    self.mj.mjv_initGeom(scn.geoms[scn.ngeom], shape, np.asarray(size, float),
                         np.asarray(pos, float), mat,
                         np.asarray(rgba or COLORS[kind], np.float32))
    scn.ngeom += 1

  def frame(self, state: Any) -> np.ndarray:
    """`uint8 [H, W, 3]` of one (unbatched) env state."""
    mj, cfg, info = self.mj, self.cfg, {k: np.asarray(v) for k, v in state.info.items()
                                       if hasattr(v, "shape")}
    d = state.data
    self.data.qpos[:] = np.asarray(d.qpos, float)
    if self.model.nmocap:
      self.data.mocap_pos[:] = np.asarray(d.mocap_pos, float)
      self.data.mocap_quat[:] = np.asarray(d.mocap_quat, float)
    mj.mj_forward(self.model, self.data)
    rxy = self.data.qpos[:2]
    self.camera.lookat[:2] = 0.5 * rxy  # half-way: the arena stays in view as it moves
    self.renderer.update_scene(self.data, self.camera)
    G = mj.mjtGeom
    for xy in info.get("hazards_xy", ()):
      self._geom("hazard", G.mjGEOM_CYLINDER, (cfg.hazard_size, 0, 0.01), (*xy, 0.01))
    if cfg.task != "Button":
      self._geom("goal", G.mjGEOM_CYLINDER, (cfg.goal_size, 0, 0.02), (*info["goal_xy"], 0.02))
    for q in info.get("vase_qpos", ()):  # planar (x, y, yaw) or free (x, y, z, quat)
      free = q.shape[-1] == 7
      pos = tuple(q[:3]) if free else (q[0], q[1], cfg.vase_size)
      yaw = 2.0 * float(np.arctan2(q[6], q[3])) if free else q[2]
      self._geom("vase", G.mjGEOM_BOX, (cfg.vase_size,) * 3, pos, yaw)
    for xy in info.get("pillars_xy", ()):
      self._geom("pillar", G.mjGEOM_CYLINDER, (cfg.pillar_size, 0, cfg.pillar_height),
                 (*xy, cfg.pillar_height))
    goal_button = int(info.get("goal_button", -1)) if cfg.task == "Button" else -1
    for i, xy in enumerate(info.get("buttons_xy", ())):
      self._geom("button", G.mjGEOM_SPHERE, (cfg.button_size,) * 3, (*xy, cfg.button_size),
                 rgba=COLORS["goal"][:3] + (1.0,) if i == goal_button else None)
    for q in info.get("gremlin_qpos", ()):  # the welded bodies: (x, y, z, quat)
      self._geom("gremlin", G.mjGEOM_BOX, (cfg.gremlin_size,) * 3, tuple(q[:3]),
                 2.0 * float(np.arctan2(q[6], q[3])))
    return self.renderer.render().copy()

  def close(self) -> None:
    self.renderer.close()


def render_episode(env: Any, act: Callable[[Any], Any] | None = None, *, steps: int | None = None,
                   seed: int = 0, height: int = 360, width: int = 480,
                   every: int = 1, hold: int = 1) -> np.ndarray:
  """Runs one episode of `act(obs [O]) -> action [A]` (None: zero actions) on an
  unbatched env and returns every `every`-th frame, `uint8 [T, H, W, 3]`. Each action
  is held for `hold` env steps (a policy trained with an action repeat)."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  gl_backend()
  steps = steps or env.episode_length
  act = act or (lambda obs: jnp.zeros(env.action_size))
  reset, step, act = jax.jit(env.reset), jax.jit(env.step), jax.jit(act)
  state = reset(jax.random.PRNGKey(seed))
  painter = Painter(env, height, width)
  frames = [painter.frame(state)]
  try:
    for t in range(steps):
      if t % hold == 0:
        action = act(state.obs)
      state = step(state, action)
      if (t + 1) % every == 0:
        frames.append(painter.frame(state))
      if bool(state.terminated):
        break
  finally:
    painter.close()
  return np.stack(frames)


def write_video(frames: np.ndarray, path: str, fps: int = 30) -> None:
  """`.gif` through Pillow, `.mp4` through imageio's ffmpeg."""
  ext = os.path.splitext(path)[1].lower()
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  if ext == ".gif":
    from PIL import Image  # pylint: disable=g-import-not-at-top
    ims = [Image.fromarray(f) for f in frames]
    ims[0].save(path, save_all=True, append_images=ims[1:], duration=int(1000 / fps), loop=0)
  elif ext == ".mp4":
    import imageio.v2 as imageio  # pylint: disable=g-import-not-at-top
    imageio.mimwrite(path, list(frames), fps=fps, macro_block_size=8)
  else:
    raise ValueError(f"--out must end in .mp4 or .gif, got {path!r}")


def policy_act(run_dir: str, seed: int | None = None) -> tuple[Callable[[Any], Any], dict[str, Any]]:
  """The run's deterministic evaluated policy (SGAWP: the safety policy) for one seed,
  as `act(obs [O]) -> action [A]`, and the run's config.json (+ `step`)."""
  import jax  # pylint: disable=g-import-not-at-top
  from sgawp_jax.training import evaluation as policies  # pylint: disable=g-import-not-at-top
  alg, state, meta = policies.load_run(run_dir)
  seeds = list(range(meta["run"]["seed"], meta["run"]["seed"] + meta["run"]["seeds"]))
  seed = seeds[0] if seed is None else seed
  if seed not in seeds:
    raise ValueError(f"seed {seed} is not in {run_dir} (seeds {seeds})")
  act, params = policies.policies(alg, state.alg)["eval"]
  one = jax.tree.map(lambda x: x[seeds.index(seed)], params)
  return (lambda obs: act(one, obs[None])[0]), {**meta, "seed": seed}


def main(argv: Sequence[str]) -> None:
  p = argparse.ArgumentParser(prog="sgawp render", description=(
      "Render one episode of a trained run's deterministic policy (SGAWP: the safety "
      "policy) offscreen to mp4 or gif."))
  p.add_argument("--run", required=True, help="run directory (sgawp train / sweep cell)")
  p.add_argument("--out", required=True, help="episode.mp4 or episode.gif")
  p.add_argument("--seed", type=int, help="which of the run's seeds (default: the first)")
  p.add_argument("--env", help="env to act in (default: the run's; same obs/action sizes)")
  p.add_argument("--steps", type=int, help="env steps (default: one full episode)")
  p.add_argument("--episode-seed", type=int, default=0, help="layout of the episode")
  p.add_argument("--every", type=int, default=2, help="keep every k-th frame")
  p.add_argument("--size", type=int, nargs=2, default=(360, 480), metavar=("H", "W"))
  a = p.parse_args(list(argv))
  from sgawp_jax.training.loop import make_env  # pylint: disable=g-import-not-at-top
  try:
    gl_backend()
  except RenderUnavailable as e:
    raise ValueError(str(e)) from e
  act, meta = policy_act(a.run, a.seed)
  env = make_env(a.env or meta["run"]["env"])
  if not hasattr(env, "mj_model"):
    raise ValueError(f"{env} has no MuJoCo model to render (a fake test env?)")
  if meta["config"].get("budget_in_state"):  # the policy reads the budget left
    from envs.wrappers import BudgetWrapper  # pylint: disable=g-import-not-at-top
    env = BudgetWrapper(env, meta["config"]["lagrange"]["cost_limit"])
  frames = render_episode(env, act, steps=a.steps, seed=a.episode_seed, height=a.size[0],
                          width=a.size[1], every=a.every,
                          hold=meta["config"].get("action_repeat", 1))
  fps = max(1, round(1.0 / (env.dt * a.every)))
  write_video(frames, a.out, fps=fps)
  print(f"wrote {a.out}: {len(frames)} frames at {fps} fps, {meta['name']} seed "
        f"{meta['seed']} (checkpoint step {meta['step']}) on {env.cfg.name}")
