"""Offscreen rendering: a few frames of a short PointButton2 episode (every object kind
but vases and pillars), the video writers, the error without any GL backend, and
the GL fallback and MUJOCO_GL handling in fresh processes."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from sgawp_jax.analysis import render


@pytest.fixture(name="backend", scope="module")
def _backend():
  try:
    return render.gl_backend()
  except render.RenderUnavailable as e:
    pytest.skip(f"no offscreen GL backend here ({e})")


def _share(frame: np.ndarray, kind: str) -> float:
  """Fraction of pixels with the hue of `kind` (shading changes brightness, not hue)."""
  f = frame.astype(float)
  r, g, b = f[..., 0], f[..., 1], f[..., 2]
  if kind == "gremlin":  # purple: red and blue well above green
    return float(((r > g + 25) & (b > g + 25)).mean())
  return float(((r > b + 40) & (r > g + 15)).mean())  # orange button


def test_frames_of_a_short_episode(backend, tmp_path):
  import envs  # pylint: disable=g-import-not-at-top
  # The C backend, the CPU default (its program compiles in a fraction of MJX's); the
  # painter reads only qpos, the mocap poses and `info`, which both backends' states carry.
  env = envs.make("PointButton2", backend="mujoco")
  frames = render.render_episode(env, lambda obs: np.array([1.0, 0.5], np.float32)[:env.action_size],
                                 steps=3, height=96, width=128)
  assert frames.shape == (4, 96, 128, 3) and frames.dtype == np.uint8
  assert frames.std() > 5  # not a blank image
  assert not np.array_equal(frames[0], frames[-1])  # the robot and the gremlins moved
  # Objects from the layout are drawn: purple gremlins and orange buttons.
  assert _share(frames[0], "gremlin") > 0 and _share(frames[0], "button") > 0
  painter = render.Painter(env, 32, 32)
  hidden = [g for g in range(painter.model.ngeom)
            if painter.model.body(painter.model.geom_bodyid[g]).name.startswith("gremlin")]
  assert hidden and all(painter.model.geom_rgba[g, 3] == 0 for g in hidden)
  assert all(env.mj_model.geom_rgba[g, 3] > 0 for g in hidden)  # the env's model untouched
  painter.close()
  for ext in ("gif", "mp4"):
    path = tmp_path / f"ep.{ext}"
    render.write_video(frames, str(path), fps=10)
    assert path.stat().st_size > 500
  from PIL import Image  # pylint: disable=g-import-not-at-top
  assert Image.open(tmp_path / "ep.gif").n_frames == 4
  with pytest.raises(ValueError, match="mp4 or .gif"):
    render.write_video(frames, str(tmp_path / "ep.avi"))


def test_no_backend_says_what_to_install(monkeypatch):
  monkeypatch.setattr(render, "_BACKEND", "")
  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.setattr(render, "probe", lambda name: f"no {name} here")
  monkeypatch.delitem(sys.modules, "OpenGL", raising=False)  # as in a process not bound yet
  with pytest.raises(render.RenderUnavailable, match=r"apt-get install -y libegl1.*libosmesa6"
                                                     r".*Tried: egl: no egl here; osmesa: no "
                                                     r"osmesa here"):
    render.gl_backend()


_CHOOSE = """
import envs  # imports mujoco (with GL off) before rendering is asked for
import mujoco
from sgawp_jax.analysis import render
model = envs.make("PointGoal1").mj_model  # physics needs no GL
data = mujoco.MjData(model)
mujoco.mj_step(model, data)
print("stepped", bool(data.time > 0))
try:
  print("chose", render.gl_backend())
except render.RenderUnavailable as e:
  print("none", e)
"""


def _choose(**env):
  full = {**os.environ, **env}
  full.pop("MUJOCO_GL", None) if "MUJOCO_GL" not in env else None
  r = subprocess.run([sys.executable, "-c", _CHOOSE], capture_output=True, text=True,
                     env=full, timeout=300)
  assert r.returncode == 0, r.stderr[-2000:]
  lines = r.stdout.strip().splitlines()
  assert "stepped True" in lines, r.stdout
  return lines[-1]


def test_egl_failure_falls_back_to_osmesa_in_a_fresh_process():
  """EGL made unusable (no vendor library): OSMesa is then tried on its own PyOpenGL
  bindings, and chosen where libOSMesa is installed."""
  out = _choose(__EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent.json")
  osmesa_ok = render.probe("osmesa") is None
  if osmesa_ok:
    assert out == "chose osmesa"
  else:
    assert out.startswith("none") and "egl: " in out and "osmesa: " in out, out
    assert "apt-get install -y libosmesa6" in out


def test_a_missing_gl_named_by_mujoco_gl_breaks_only_rendering():
  """MUJOCO_GL=osmesa without libOSMesa: envs import and step (and so training and
  evaluation run); rendering says what to install."""
  if render.probe("osmesa") is None:
    pytest.skip("libOSMesa is installed here: MUJOCO_GL=osmesa works")
  out = _choose(MUJOCO_GL="osmesa")
  assert out.startswith("none") and "Tried: osmesa: " in out and "libosmesa6" in out, out

