"""SGAWP (Safety Goes Along with Performance) and safe-RL baselines in JAX on MuJoCo.

    from sgawp_jax import train, evaluate, load_run
    train(env="PointGoal1", preset="guided-lagrangian", total_steps=1_000_000, out="runs/x")

Packages: `training` (the loop every algorithm runs through), `learners` (SAC, DDPG,
buffer, multiplier), `sgawp` (the paper's method), `baselines`, `sweeps`, `analysis`,
`cli`.
"""

from sgawp_jax.api import evaluate, load_run, train
from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.learners.lagrange import LagrangeConfig
from sgawp_jax.sgawp.config import CuriosityConfig, SGAWPConfig, ShieldConfig, ThresholdConfig
from sgawp_jax.sgawp.presets import COMBOS, PRESETS, combo, make_config, preset
from sgawp_jax.sgawp.threshold import three_point_threshold
from sgawp_jax.training.config import RunConfig

try:
  from importlib.metadata import version as _version
  __version__ = _version("sgawp-jax")
except Exception:  # pylint: disable=broad-except  # a source tree that is not installed
  __version__ = "0.1.0"

__all__ = [
    "BufferConfig", "COMBOS", "CuriosityConfig", "LagrangeConfig", "LearnerConfig", "PRESETS",
    "RunConfig", "SGAWPConfig", "ShieldConfig", "ThresholdConfig", "combo", "evaluate",
    "load_run", "make_config", "preset", "three_point_threshold", "train",
]
