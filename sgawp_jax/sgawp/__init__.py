"""SGAWP, the paper's method: the vectorised iteration (`agent`), its configs and named
presets, the three-point threshold, curiosity and the shield."""
