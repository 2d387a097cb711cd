"""Sweeps: TOML grids of envs x algorithms x seeds (`spec`), their runner and locks."""
