"""Baseline algorithms on the one training loop (see `sgawp_jax.training.algorithm` for the contract).

`sgawp_jax.training.registry` maps the CLI names (`ppo`, `trpo`, `ppo-lag`, ...) to these modules.
"""
