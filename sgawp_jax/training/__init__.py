"""The runtime every algorithm runs through: the algorithm contract (`algorithm`), the one
training loop (`loop`), the registry of `--algo` names (`registry`), the run config, run
directories, checkpoints, evaluation, devices and many processes."""
