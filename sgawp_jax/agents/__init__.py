"""Baseline algorithms on the one training loop (see `sgawp_jax.algorithm` for the contract).

`sgawp_jax.algos` maps the CLI names (`ppo`, `trpo`, `ppo-lag`, ...) to these modules.
"""
