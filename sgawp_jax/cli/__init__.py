"""The `sgawp` command (`main`) and its `train` / `eval` / `bench train` entries (`train`)."""
