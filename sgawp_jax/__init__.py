"""SGAWP (Safety Goes Along with Performance) in JAX: learners, shared buffer, three-point
threshold, curiosity and the chunked, seed-vmapped trainer."""

from sgawp_jax.config import SGAWPConfig
from sgawp_jax.presets import PRESETS, make_config, preset
from sgawp_jax.threshold import three_point_threshold

__all__ = ["PRESETS", "SGAWPConfig", "make_config", "preset", "three_point_threshold"]
